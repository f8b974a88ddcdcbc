//! The YCB-Video class table: ids, names, the symmetric set and the model extents, and the
//! 21-object [`ObjectSet`] built from it.

use frames::{ClassId, ObjectInfo, ObjectSet};

/// Number of network classes, background included (0 = background, 1..=21 the objects).
pub const NUM_CLASSES: usize = 22;

/// Number of objects (classes without background).
pub const NUM_OBJECTS: usize = NUM_CLASSES - 1;

/// Class names indexed by class id; index 0 is background and 1..=21 follow YCB-Video's `classes.txt`.
pub const CLASS_NAMES: [&str; NUM_CLASSES] = [
    "background",
    "002_master_chef_can",
    "003_cracker_box",
    "004_sugar_box",
    "005_tomato_soup_can",
    "006_mustard_bottle",
    "007_tuna_fish_can",
    "008_pudding_box",
    "009_gelatin_box",
    "010_potted_meat_can",
    "011_banana",
    "019_pitcher_base",
    "021_bleach_cleanser",
    "024_bowl",
    "025_mug",
    "035_power_drill",
    "036_wood_block",
    "037_scissors",
    "040_large_marker",
    "051_large_clamp",
    "052_extra_large_clamp",
    "061_foam_brick",
];

/// The classes evaluated with ADD-S: bowl, wood block, large clamp, extra-large clamp and foam brick.
pub const SYMMETRIC_CLASSES: [ClassId; 5] = [
    ClassId(13),
    ClassId(16),
    ClassId(19),
    ClassId(20),
    ClassId(21),
];

/// Model extents in metres (x, y, z), 2·max|coordinate| per axis, indexed by class id
/// (row 0, background, is zero). Values of YCB-Video's `extents.txt`.
pub const EXTENTS_M: [[f64; 3]; NUM_CLASSES] = [
    [0.0, 0.0, 0.0],
    [0.105098, 0.103336, 0.147140],
    [0.072948, 0.167432, 0.223122],
    [0.051228, 0.097062, 0.184740],
    [0.068346, 0.070898, 0.118506],
    [0.099712, 0.071530, 0.215002],
    [0.085656, 0.085848, 0.041788],
    [0.140458, 0.136312, 0.044982],
    [0.092226, 0.102030, 0.037278],
    [0.106770, 0.061462, 0.099400],
    [0.146328, 0.202874, 0.039542],
    [0.159810, 0.157306, 0.293620],
    [0.112422, 0.072590, 0.277178],
    [0.161696, 0.163252, 0.060978],
    [0.133400, 0.094318, 0.084588],
    [0.202122, 0.229442, 0.061552],
    [0.106668, 0.108480, 0.240242],
    [0.110210, 0.257878, 0.015808],
    [0.021110, 0.125212, 0.019532],
    [0.140818, 0.174792, 0.040068],
    [0.210450, 0.185262, 0.036514],
    [0.052900, 0.077960, 0.067918],
];

/// The object with this id, or `None` outside 1..=21.
pub fn object_class(id: u8) -> Option<ClassId> {
    (id >= 1 && usize::from(id) < NUM_CLASSES).then_some(ClassId(id))
}

/// All 21 objects, in id order.
pub fn object_classes() -> impl Iterator<Item = ClassId> {
    (1..NUM_CLASSES as u8).map(ClassId)
}

/// The class whose name is `name` (exact, as in `classes.txt`).
pub fn class_from_name(name: &str) -> Option<ClassId> {
    CLASS_NAMES
        .iter()
        .position(|n| *n == name)
        .map(|i| ClassId(i as u8))
}

/// The class name (`"background"` for 0, `"unknown"` outside the table).
pub fn class_name(class: ClassId) -> &'static str {
    CLASS_NAMES.get(class.index()).copied().unwrap_or("unknown")
}

/// Whether the class is in the symmetric set evaluated with ADD-S.
pub fn is_symmetric(class: ClassId) -> bool {
    SYMMETRIC_CLASSES.contains(&class)
}

/// The dataset's extents of the model in metres, or `None` for background and ids outside the table.
pub fn class_extents_m(class: ClassId) -> Option<[f64; 3]> {
    (class.0 >= 1)
        .then(|| EXTENTS_M.get(class.index()).copied())
        .flatten()
}

/// YCB-Video's 21 classes as an [`ObjectSet`] (`classes.txt` order, `extents.txt`, the symmetric
/// list of the YCB-Video toolbox), with dataset id = class id.
pub fn ycb_video_objects() -> ObjectSet {
    let objects = (1..NUM_CLASSES)
        .map(|k| ObjectInfo {
            dataset_id: k as u32,
            name: CLASS_NAMES[k].to_string(),
            extents_m: EXTENTS_M[k],
            diameter_m: None,
            symmetric: SYMMETRIC_CLASSES.contains(&ClassId(k as u8)),
        })
        .collect();
    // The table has 21 distinct ids and names and finite extents, which `ObjectSet::new` accepts
    // (`the_ycb_catalogue_is_the_class_table` checks it).
    ObjectSet::new(objects, "YCB-Video's class table")
        .unwrap_or_else(|e| unreachable!("the YCB-Video class table is a valid object set: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_ids() {
        for (i, name) in CLASS_NAMES.iter().enumerate() {
            assert_eq!(class_from_name(name), Some(ClassId(i as u8)));
            assert_eq!(class_name(ClassId(i as u8)), *name);
        }
        assert_eq!(object_class(22), None);
        assert_eq!(object_class(0), None);
        assert!(is_symmetric(class_from_name("024_bowl").expect("bowl")));
    }

    #[test]
    fn the_ycb_catalogue_is_the_class_table() {
        let set = ycb_video_objects();
        assert_eq!(set.num_classes(), NUM_CLASSES);
        assert_eq!(set.class_names(), CLASS_NAMES);
        let symmetric: Vec<u8> = SYMMETRIC_CLASSES.iter().map(|c| c.0).collect();
        assert_eq!(set.symmetric_classes(), symmetric);
        assert_eq!(set.extents_by_class(), EXTENTS_M);
        assert_eq!(set.class_of(13), Some(ClassId(13)));
        assert_eq!(set.name(ClassId(4)), "005_tomato_soup_can");
    }
}
