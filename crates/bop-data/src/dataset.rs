//! Paths of a BOP dataset (the BOP-scenewise layout of bop_toolkit's
//! `docs/bop_datasets_format.md`) and of its scenes.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// A BOP dataset folder (`lmo/`, `ycbv/`, …): models, target lists and splits of scenes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BopDataset {
    root: PathBuf,
}

impl BopDataset {
    /// A dataset at `root`, which must be a folder. Nothing else is read.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self> {
        let root = root.into();
        let meta = std::fs::metadata(&root).map_err(|e| Error::io(&root, e))?;
        if !meta.is_dir() {
            return Err(Error::Layout {
                path: root,
                reason: "is not a folder; a BOP dataset is a folder with models/ and test/"
                    .to_string(),
            });
        }
        Ok(Self { root })
    }

    /// `camera.json`: the image size and nominal intrinsics.
    pub fn camera_path(&self) -> PathBuf {
        self.root.join("camera.json")
    }

    /// The dataset folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `models_eval/`: the resampled meshes the BOP evaluation computes errors on.
    pub fn models_eval_dir(&self) -> PathBuf {
        self.root.join("models_eval")
    }

    /// `models/`: the full meshes (rendering, VSD).
    pub fn models_dir(&self) -> PathBuf {
        self.root.join("models")
    }

    /// `models_eval/models_info.json`.
    pub fn models_eval_info_path(&self) -> PathBuf {
        self.models_eval_dir().join("models_info.json")
    }

    /// `models_eval/obj_OBJID.ply` (the id in six digits).
    pub fn model_eval_path(&self, obj_id: u32) -> PathBuf {
        self.models_eval_dir().join(model_file_name(obj_id))
    }

    /// `models/obj_OBJID.ply` (the id in six digits).
    pub fn model_path(&self, obj_id: u32) -> PathBuf {
        self.models_dir().join(model_file_name(obj_id))
    }

    /// `test_targets_bop19.json`.
    pub fn targets_bop19_path(&self) -> PathBuf {
        self.root.join("test_targets_bop19.json")
    }

    /// The scene `SPLIT/SCENEID` (the id in six digits), e.g. `split = "test"`.
    pub fn scene(&self, split: &str, scene_id: u32) -> BopScene {
        BopScene {
            scene_id,
            dir: self.root.join(split).join(format!("{scene_id:06}")),
        }
    }

    /// The scene ids of a split: its sub-folders named by digits, in ascending order.
    pub fn scene_ids(&self, split: &str) -> Result<Vec<u32>> {
        let dir = self.root.join(split);
        let mut ids = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            if !name.is_empty()
                && name.bytes().all(|b| b.is_ascii_digit())
                && entry.path().is_dir()
                && let Ok(id) = name.parse::<u32>()
            {
                ids.push(id);
            }
        }
        ids.sort_unstable();
        Ok(ids)
    }
}

/// `obj_OBJID.ply`, the id in six digits.
pub fn model_file_name(obj_id: u32) -> String {
    format!("obj_{obj_id:06}.ply")
}

/// One scene folder: its annotation files and per-image files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BopScene {
    /// The scene id.
    pub scene_id: u32,
    /// The scene folder (`test/000002`).
    pub dir: PathBuf,
}

impl BopScene {
    /// `scene_gt.json`.
    pub fn scene_gt_path(&self) -> PathBuf {
        self.dir.join("scene_gt.json")
    }

    /// `scene_camera.json`.
    pub fn scene_camera_path(&self) -> PathBuf {
        self.dir.join("scene_camera.json")
    }

    /// `scene_gt_info.json`.
    pub fn scene_gt_info_path(&self) -> PathBuf {
        self.dir.join("scene_gt_info.json")
    }

    /// `depth/IMID.png`.
    pub fn depth_path(&self, im_id: u32) -> PathBuf {
        self.dir.join("depth").join(format!("{im_id:06}.png"))
    }

    /// `mask_visib/IMID_GTID.png`: the visible part of ground-truth instance `gt_index`.
    pub fn mask_visib_path(&self, im_id: u32, gt_index: usize) -> PathBuf {
        self.dir
            .join("mask_visib")
            .join(format!("{im_id:06}_{gt_index:06}.png"))
    }

    /// `mask/IMID_GTID.png`: the whole silhouette of ground-truth instance `gt_index`.
    pub fn mask_path(&self, im_id: u32, gt_index: usize) -> PathBuf {
        self.dir
            .join("mask")
            .join(format!("{im_id:06}_{gt_index:06}.png"))
    }

    /// `rgb/IMID.png`.
    pub fn rgb_path(&self, im_id: u32) -> PathBuf {
        self.dir.join("rgb").join(format!("{im_id:06}.png"))
    }
}
