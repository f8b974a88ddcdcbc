//! Generator of synthetic datasets in the exact YCB-Video layout.
//!
//! 21 procedural stand-ins for the YCB-Video objects (Xiang et al., PoseCNN, RSS 2018) are rendered by a
//! CPU rasteriser (`mesh-raster`), so that training, evaluation and the demo run on a fresh machine without the
//! real dataset.
//!
//! - [`object_mesh`], [`object_points`] and [`albedo`]: the objects, in metres, with the dataset's extents.
//! - [`render_frame`]: colour, depth, label and vertmap of posed objects, without touching files.
//! - [`generate`] with a [`SynthConfig`]: a whole dataset root (`data/`, `data_syn/`, `models/`,
//!   `image_sets/`, `classes.txt`) that `ycb_data` reads like the real one.
//! - [`generate_bop`]: the same videos as a dataset in the BOP layout (`camera.json`, `models/`,
//!   `models_eval/`, `train_pbr/`, `test/`, `test_targets_bop19.json`) that `bop_data` reads.

pub mod bop;
mod error;
mod generate;
mod mesh;
mod model_renders;
mod objects;
mod raster;
mod scene;

pub use bop::{BOP_DEPTH_SCALE, BOP_TEST_SPLIT, BOP_TRAIN_SPLIT, BopSummary, generate_bop};
pub use error::{Result, SynthError};
pub use generate::{FACTOR_DEPTH, MARKER_FILE, Summary, SynthConfig, generate};
pub use mesh::Mesh;
pub use model_renders::{ModelRenderConfig, ModelRenderSummary, render_models};
pub use objects::{POINTS_PER_MODEL, albedo, object_mesh, object_points};
pub use raster::{
    Drawable, Light, ObjectPose, Paint, RenderedFrame, render_drawables, render_frame,
};
pub use scene::{ClassSubset, ObjectsPerFrame, Scene, SceneOptions, sample_camera, sample_scene};
