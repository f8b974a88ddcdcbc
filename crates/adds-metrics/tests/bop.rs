//! BOP19 CSV lines: field order, units, and the one-time-per-image rule.

use crate::common::pose;
use adds_metrics::{BOP19_HEADER, BopRow, Error, bop19_csv, bop19_line};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

#[test]
fn line_is_row_major_in_millimetres() {
    let cam_from_obj = Isometry3::from_parts(
        Translation3::new(-0.0177, 0.1036, 0.778),
        UnitQuaternion::from_euler_angles(0.0, 0.0, std::f32::consts::FRAC_PI_2),
    );
    let row = BopRow::from_pose(59, 1034, 6, 0.5, &cam_from_obj, 27.75);
    let line = bop19_line(&row);
    let fields: Vec<&str> = line.split(',').collect();
    assert_eq!(fields.len(), 7);
    assert_eq!(&fields[..4], &["59", "1034", "6", "0.5"]);
    assert_eq!(fields[6], "27.75");
    let r: Vec<f32> = fields[4].split(' ').map(|v| v.parse().unwrap()).collect();
    // A quarter turn about z: the first row is (0, −1, 0).
    let expected = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    assert_eq!(r.len(), 9);
    for (got, want) in r.iter().zip(expected) {
        assert!((got - want).abs() < 1e-6, "{r:?}");
    }
    let t: Vec<f32> = fields[5].split(' ').map(|v| v.parse().unwrap()).collect();
    for (got, want) in t.iter().zip([-17.7, 103.6, 778.0]) {
        assert!((got - want).abs() < 1e-3, "{t:?}");
    }
}

#[test]
fn file_text_has_the_header_and_checks_times() {
    let p = pose([0.1, 0.2, 0.3], [0.0, 0.0, 1.0]);
    let rows = [
        BopRow::from_pose(48, 1, 1, 0.9, &p, 0.05),
        BopRow::from_pose(48, 1, 2, 0.8, &p, 0.05),
        BopRow::from_pose(48, 2, 1, 0.7, &p, 0.06),
    ];
    let text = bop19_csv(&rows).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], BOP19_HEADER);
    assert_eq!(lines.len(), 4);
    assert!(text.ends_with('\n'));
    assert_eq!(lines[3], bop19_line(&rows[2]));

    let mut inconsistent = rows;
    inconsistent[1].time_s = 0.07;
    assert_eq!(
        bop19_csv(&inconsistent),
        Err(Error::InconsistentImageTime {
            scene_id: 48,
            im_id: 1,
            first_s: 0.05,
            other_s: 0.07
        })
    );
    let mut broken = rows;
    broken[2].t_mm[0] = f32::NAN;
    assert_eq!(
        bop19_csv(&broken),
        Err(Error::NonFiniteBopRow {
            scene_id: 48,
            im_id: 2,
            obj_id: 1
        })
    );
    assert_eq!(bop19_csv(&[]).unwrap(), format!("{BOP19_HEADER}\n"));
}
