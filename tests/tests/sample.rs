//! The real-sample locator finds the folder when it is there and names it when it is not.

use convposecnn_e2e::{locate_sample, ycb_sample_dir};
use std::path::Path;

#[test]
fn sample_locator_points_at_a_dataset_root() {
    let Some(dir) = ycb_sample_dir("sample_locator_points_at_a_dataset_root") else {
        return;
    };
    assert!(
        dir.join("classes.txt").is_file(),
        "{} has no classes.txt",
        dir.display()
    );
    assert!(dir.join("models/025_mug/points.xyz").is_file());
}

#[test]
fn missing_sample_names_the_folder_it_looked_at() {
    let bogus = Path::new("/nonexistent/ycb-sample");
    assert_eq!(locate_sample(Some(bogus)), Err(bogus.to_path_buf()));
}
