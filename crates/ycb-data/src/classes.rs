//! The YCB-Video class table: ids, names, the symmetric set and the model extents.

use std::fmt;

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

/// A network class: 0 is background, 1..=21 are the YCB-Video objects in `classes.txt` order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ClassId(pub u8);

impl ClassId {
    /// The background class.
    pub const BACKGROUND: ClassId = ClassId(0);

    /// The class with this id, or `None` outside 0..=21.
    pub fn new(id: u8) -> Option<ClassId> {
        (usize::from(id) < NUM_CLASSES).then_some(ClassId(id))
    }

    /// The object with this id, or `None` outside 1..=21.
    pub fn object(id: u8) -> Option<ClassId> {
        (id >= 1 && usize::from(id) < NUM_CLASSES).then_some(ClassId(id))
    }

    /// All 21 objects, in id order.
    pub fn objects() -> impl Iterator<Item = ClassId> {
        (1..NUM_CLASSES as u8).map(ClassId)
    }

    /// The class whose name is `name` (exact, as in `classes.txt`).
    pub fn from_name(name: &str) -> Option<ClassId> {
        CLASS_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| ClassId(i as u8))
    }

    /// The id as a table index.
    pub fn index(self) -> usize {
        usize::from(self.0)
    }

    /// The class name (`"background"` for 0, `"unknown"` outside the table).
    pub fn name(self) -> &'static str {
        CLASS_NAMES.get(self.index()).copied().unwrap_or("unknown")
    }

    /// Whether the class is in the symmetric set evaluated with ADD-S.
    pub fn is_symmetric(self) -> bool {
        SYMMETRIC_CLASSES.contains(&self)
    }

    /// The dataset's extents of the model in metres, or `None` for background and ids outside the table.
    pub fn extents_m(self) -> Option<[f64; 3]> {
        (self.0 >= 1)
            .then(|| EXTENTS_M.get(self.index()).copied())
            .flatten()
    }
}

impl fmt::Display for ClassId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.0, self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_ids() {
        for (i, name) in CLASS_NAMES.iter().enumerate() {
            assert_eq!(ClassId::from_name(name), Some(ClassId(i as u8)));
        }
        assert_eq!(ClassId::new(22), None);
        assert_eq!(ClassId::object(0), None);
    }
}
