//! `ObjectSet`: the objects of whichever dataset is open, as data: ids, names, extents,
//! diameters and which are symmetric; and [`ClassId`], the network's name for one of them.
//!
//! The network's classes are dense: class 0 is background and class `k` (1..=N) is the set's
//! k-th object; `dataset_id` keeps the id the dataset's files use (YCB-Video's class id, BOP's
//! `obj_id`), so results can be written back in the dataset's own terms. Each reader builds its
//! dataset's set (YCB-Video's 21 classes are `ycb_data::ycb_video_objects()`).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A network class: 0 is background, 1..=N are the open dataset's objects in its
/// [`ObjectSet`] order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ClassId(pub u8);

impl ClassId {
    /// The background class.
    pub const BACKGROUND: ClassId = ClassId(0);

    /// The id as a table index.
    pub fn index(self) -> usize {
        usize::from(self.0)
    }
}

/// The most objects a set holds: class ids are `u8` and 0 is background.
pub const MAX_OBJECTS: usize = 255;

/// One object of a dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    /// The id the dataset's files use: YCB-Video's class id, BOP's `obj_id`.
    pub dataset_id: u32,
    /// A readable name: YCB-Video's folder name (`004_sugar_box`), BOP's `obj_000005`.
    pub name: String,
    /// The model's extent per axis in metres (YCB-Video: `extents.txt`, 2·max|coordinate|;
    /// BOP: `size_x`, `size_y`, `size_z` of `models_info.json`).
    pub extents_m: [f64; 3],
    /// The largest distance between two model points in metres, when the dataset gives it.
    pub diameter_m: Option<f64>,
    /// Whether the object is evaluated with ADD-S (YCB-Video's symmetric list; BOP: a
    /// discrete or continuous symmetry in `models_info.json`).
    pub symmetric: bool,
}

/// The objects of a dataset, in network class order: entry k−1 is class k.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectSet {
    objects: Vec<ObjectInfo>,
}

impl ObjectSet {
    /// A set of 1..=255 objects with distinct dataset ids, positive finite extents and unique
    /// names; `source` names where they came from in errors.
    pub fn new(objects: Vec<ObjectInfo>, source: &str) -> Result<Self> {
        let bad = |reason: String| Error::Config {
            reason: format!("{source}: {reason}"),
        };
        if objects.is_empty() || objects.len() > MAX_OBJECTS {
            return Err(bad(format!(
                "{} objects; a dataset needs 1..={MAX_OBJECTS}",
                objects.len()
            )));
        }
        let mut ids = std::collections::BTreeSet::new();
        let mut names = std::collections::BTreeSet::new();
        for o in &objects {
            if !ids.insert(o.dataset_id) {
                return Err(bad(format!("object id {} is listed twice", o.dataset_id)));
            }
            if !names.insert(o.name.as_str()) {
                return Err(bad(format!("object name `{}` is used twice", o.name)));
            }
            if !o.extents_m.iter().all(|e| e.is_finite() && *e >= 0.0) {
                return Err(bad(format!(
                    "object {} has extents {:?} m",
                    o.dataset_id, o.extents_m
                )));
            }
        }
        Ok(Self { objects })
    }

    /// The objects in class order (entry k−1 is class k).
    pub fn objects(&self) -> &[ObjectInfo] {
        &self.objects
    }

    /// Number of objects (without background).
    pub fn len(&self) -> usize {
        self.objects.len()
    }

    /// Never true: a set holds at least one object.
    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// Number of network classes, background included.
    pub fn num_classes(&self) -> usize {
        self.objects.len() + 1
    }

    /// The object of network class `class` (1..=N); `None` for background or beyond the set.
    pub fn get(&self, class: ClassId) -> Option<&ObjectInfo> {
        class
            .index()
            .checked_sub(1)
            .and_then(|i| self.objects.get(i))
    }

    /// The network class of the object the dataset calls `dataset_id`.
    pub fn class_of(&self, dataset_id: u32) -> Option<ClassId> {
        self.objects
            .iter()
            .position(|o| o.dataset_id == dataset_id)
            .map(|i| ClassId(i as u8 + 1))
    }

    /// The object classes 1..=N in order.
    pub fn classes(&self) -> impl Iterator<Item = ClassId> + '_ {
        (1..=self.objects.len()).map(|k| ClassId(k as u8))
    }

    /// Class names indexed by class id, `"background"` first.
    pub fn class_names(&self) -> Vec<&str> {
        std::iter::once("background")
            .chain(self.objects.iter().map(|o| o.name.as_str()))
            .collect()
    }

    /// The name of `class`, `"background"` for 0 and `"unknown"` beyond the set.
    pub fn name(&self, class: ClassId) -> &str {
        if class == ClassId::BACKGROUND {
            return "background";
        }
        self.get(class).map_or("unknown", |o| o.name.as_str())
    }

    /// The ids of the classes evaluated with ADD-S.
    pub fn symmetric_classes(&self) -> Vec<u8> {
        self.classes()
            .filter(|c| self.get(*c).is_some_and(|o| o.symmetric))
            .map(|c| c.0)
            .collect()
    }

    /// Extents in metres indexed by class id; row 0 (background) is zero.
    pub fn extents_by_class(&self) -> Vec<[f64; 3]> {
        std::iter::once([0.0; 3])
            .chain(self.objects.iter().map(|o| o.extents_m))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dataset_ids_map_to_dense_classes() {
        let object = |id: u32| ObjectInfo {
            dataset_id: id,
            name: format!("obj_{id:06}"),
            extents_m: [0.1, 0.1, 0.1],
            diameter_m: Some(0.17),
            symmetric: id == 10,
        };
        let set = ObjectSet::new(vec![object(1), object(5), object(10)], "test").unwrap();
        assert_eq!(set.num_classes(), 4);
        assert_eq!(set.class_of(5), Some(ClassId(2)));
        assert_eq!(set.class_of(2), None);
        assert_eq!(set.get(ClassId(3)).unwrap().dataset_id, 10);
        assert_eq!(set.symmetric_classes(), [3]);
        assert!(set.get(ClassId(0)).is_none() && set.get(ClassId(4)).is_none());
        let twice = ObjectSet::new(vec![object(1), object(1)], "models_info.json");
        let message = twice.unwrap_err().to_string();
        assert!(message.contains("models_info.json") && message.contains("id 1"));
        assert!(ObjectSet::new(Vec::new(), "x").is_err());
    }
}
