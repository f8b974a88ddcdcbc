//! Random scenes (objects resting on a table, or floating), camera views of them, lights and
//! procedural backgrounds.
//!
//! The world frame has z up; the table, when there is one, is the plane z = 0.

use std::f64::consts::{PI, TAU};
use std::fmt;
use std::str::FromStr;

use frames::{ClassId, Intrinsics};
use nalgebra::{
    Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3,
};
use rand::Rng;
use ycb_data::{NUM_OBJECTS, class_extents_m, class_from_name, object_class, object_classes};

use crate::error::{Result, SynthError};
use crate::objects::object_mesh;
use crate::raster::Light;

/// How many objects a scene holds: an inclusive range `min..=max` within 1..=21.
///
/// Parses from `"A..B"` (inclusive, as the CLI's `--objects-per-frame 3..6`), `"A..=B"` or `"A"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObjectsPerFrame {
    pub(crate) min: usize,
    pub(crate) max: usize,
}

impl ObjectsPerFrame {
    /// The range `min..=max`; fails unless 1 <= min <= max <= 21.
    pub fn new(min: usize, max: usize) -> Result<Self> {
        if min == 0 || min > max || max > NUM_OBJECTS {
            return Err(SynthError::ObjectsPerFrame {
                text: format!("{min}..{max}"),
            });
        }
        Ok(Self { min, max })
    }

    /// Fewest objects in a frame.
    pub fn min(&self) -> usize {
        self.min
    }

    /// Most objects in a frame.
    pub fn max(&self) -> usize {
        self.max
    }
}

impl FromStr for ObjectsPerFrame {
    type Err = SynthError;

    fn from_str(s: &str) -> Result<Self> {
        let bad = || SynthError::ObjectsPerFrame {
            text: s.to_string(),
        };
        let (a, b) = match s.split_once("..") {
            Some((a, b)) => (a, b.strip_prefix('=').unwrap_or(b)),
            None => (s, s),
        };
        let parse = |t: &str| t.trim().parse::<usize>().map_err(|_| bad());
        Self::new(parse(a)?, parse(b)?).map_err(|_| bad())
    }
}

impl fmt::Display for ObjectsPerFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}..{}", self.min, self.max)
    }
}

/// The object classes scenes are drawn from: a non-empty subset of the 21 YCB-Video objects.
///
/// Parses from a comma-separated list of class ids or names, as the CLI's
/// `--classes 2,004_sugar_box,13`; `"all"` is every object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClassSubset {
    /// Bit `i` set: class id `i` is in the subset (bits 1..=21 only).
    bits: u32,
}

impl ClassSubset {
    /// All 21 objects.
    pub fn all() -> Self {
        Self {
            bits: ((1u32 << NUM_OBJECTS) - 1) << 1,
        }
    }

    /// The subset holding `classes`; fails when it is empty or names the background.
    pub fn new(classes: impl IntoIterator<Item = ClassId>) -> Result<Self> {
        let mut bits = 0u32;
        for c in classes {
            if object_class(c.0).is_none() {
                return Err(SynthError::Config {
                    reason: format!("class id {} is not an object id (1..={NUM_OBJECTS})", c.0),
                });
            }
            bits |= 1 << c.0;
        }
        if bits == 0 {
            return Err(SynthError::Config {
                reason: "the class subset is empty".to_string(),
            });
        }
        Ok(Self { bits })
    }

    /// The classes in ascending id order.
    pub fn classes(self) -> Vec<ClassId> {
        object_classes()
            .filter(|c| self.bits & (1 << c.0) != 0)
            .collect()
    }

    /// Number of classes.
    pub fn len(self) -> usize {
        self.bits.count_ones() as usize
    }

    /// Never true: a subset holds at least one class.
    pub fn is_empty(self) -> bool {
        self.bits == 0
    }
}

impl FromStr for ClassSubset {
    type Err = SynthError;

    fn from_str(s: &str) -> Result<Self> {
        if s.trim() == "all" {
            return Ok(Self::all());
        }
        let classes = s
            .split(',')
            .map(|item| {
                let item = item.trim();
                item.parse::<u8>()
                    .ok()
                    .and_then(object_class)
                    .or_else(|| class_from_name(item))
                    .ok_or_else(|| SynthError::Config {
                        reason: format!(
                            "`{item}` in `{s}` is neither an object id 1..={NUM_OBJECTS} nor a YCB-Video object name such as 004_sugar_box"
                        ),
                    })
            })
            .collect::<Result<Vec<_>>>()?;
        Self::new(classes)
    }
}

impl fmt::Display for ClassSubset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if *self == Self::all() {
            return write!(f, "all");
        }
        let ids: Vec<String> = self.classes().iter().map(|c| c.0.to_string()).collect();
        write!(f, "{}", ids.join(","))
    }
}

/// What a scene looks like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneOptions {
    /// Number of distinct objects.
    pub objects_per_frame: ObjectsPerFrame,
    /// The classes drawn from; a scene holds at most `classes.len()` objects.
    pub classes: ClassSubset,
    /// Objects rest on the table plane z = 0 in one of their face-down poses; otherwise they float
    /// with uniformly random orientations.
    pub table_plane: bool,
}

/// A set of distinct objects placed in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Each object's class and pose `world_from_obj`.
    pub objects: Vec<(ClassId, Isometry3<f64>)>,
    /// The point cameras look at: the mean of the object origins.
    pub centre: Point3<f64>,
    /// Whether the objects rest on the table plane z = 0.
    pub table_plane: bool,
}

/// Gap kept between the footprints of neighbouring objects, in metres.
const PLACEMENT_GAP_M: f64 = 0.005;
/// Tries to find a free place for one object before it is allowed to overlap.
const PLACEMENT_TRIES: usize = 200;

/// Model points of `class` rotated by `rotation`, in f64.
fn rotated_vertices(class: ClassId, rotation: &UnitQuaternion<f64>) -> Vec<Vector3<f64>> {
    object_mesh(class)
        .map(|m| {
            m.positions
                .iter()
                .map(|p| rotation * p.coords.cast::<f64>())
                .collect()
        })
        .unwrap_or_default()
}

/// A uniformly random rotation (Shoemake's subgroup algorithm).
fn random_rotation(rng: &mut impl Rng) -> UnitQuaternion<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = nalgebra::Quaternion::new(
        b * (TAU * u3).cos(),
        a * (TAU * u2).sin(),
        a * (TAU * u2).cos(),
        b * (TAU * u3).sin(),
    );
    UnitQuaternion::from_quaternion(q)
}

/// A face-down resting orientation: one of the six model axes points down, chosen with probability
/// proportional to the area of the face it leaves on the table, then a random turn about z.
fn resting_rotation(class: ClassId, rng: &mut impl Rng) -> UnitQuaternion<f64> {
    let e = class_extents_m(class).unwrap_or([0.1; 3]);
    let face_area = [e[1] * e[2], e[0] * e[2], e[0] * e[1]];
    let total: f64 = face_area.iter().sum::<f64>() * 2.0;
    let mut pick = rng.random::<f64>() * total;
    let mut down = (2, 1.0);
    'choose: for (axis, area) in face_area.iter().enumerate() {
        for sign in [1.0, -1.0] {
            pick -= area;
            if pick <= 0.0 {
                down = (axis, sign);
                break 'choose;
            }
        }
    }
    let mut axis = Vector3::zeros();
    axis[down.0] = down.1;
    let tip = UnitQuaternion::rotation_between(&axis, &-Vector3::z())
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI));
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random::<f64>() * TAU) * tip
}

/// Draws a scene: distinct classes of `options.classes`, non-overlapping where possible.
pub fn sample_scene(options: &SceneOptions, rng: &mut impl Rng) -> Scene {
    let range = options.objects_per_frame;
    let pool = options.classes.classes();
    let count = rng.random_range(range.min()..=range.max()).min(pool.len());
    let ids = rand::seq::index::sample(rng, pool.len(), count);
    let mut objects = Vec::with_capacity(count);
    // Placed objects as (centre, radius) circles on the table, or spheres when floating.
    let mut placed: Vec<(Vector3<f64>, f64)> = Vec::with_capacity(count);
    let spread_m = 0.12 + 0.035 * count as f64;
    for id in ids.iter() {
        let class = pool[id];
        let rotation = if options.table_plane {
            resting_rotation(class, rng)
        } else {
            random_rotation(rng)
        };
        let vertices = rotated_vertices(class, &rotation);
        let (radius, lift) = if options.table_plane {
            let footprint = vertices.iter().map(|v| v.xy().norm()).fold(0.0, f64::max);
            let lowest = vertices.iter().map(|v| v.z).fold(f64::INFINITY, f64::min);
            (footprint, -lowest)
        } else {
            (vertices.iter().map(|v| v.norm()).fold(0.0, f64::max), 0.0)
        };
        let mut position = Vector3::zeros();
        for _ in 0..PLACEMENT_TRIES {
            let candidate = if options.table_plane {
                let (r, a) = (
                    spread_m * rng.random::<f64>().sqrt(),
                    rng.random::<f64>() * TAU,
                );
                Vector3::new(r * a.cos(), r * a.sin(), lift)
            } else {
                let dir = random_rotation(rng) * Vector3::z();
                dir * (spread_m * rng.random::<f64>().cbrt())
            };
            position = candidate;
            let free = placed.iter().all(|(c, r)| {
                let d = if options.table_plane {
                    (c.xy() - candidate.xy()).norm()
                } else {
                    (c - candidate).norm()
                };
                d >= r + radius + PLACEMENT_GAP_M
            });
            if free {
                break;
            }
        }
        placed.push((position, radius));
        objects.push((
            class,
            Isometry3::from_parts(Translation3::from(position), rotation),
        ));
    }
    let centre = Point3::from(
        objects
            .iter()
            .map(|(_, p)| p.translation.vector)
            .sum::<Vector3<f64>>()
            / objects.len().max(1) as f64,
    );
    Scene {
        objects,
        centre,
        table_plane: options.table_plane,
    }
}

/// Camera distance to the scene centre, in metres (YCB-Video's objects are mostly 0.5–1.2 m away).
const CAMERA_DISTANCE_M: std::ops::Range<f64> = 0.75..1.25;

/// A random view of `scene`: `cam_from_world` with the camera's x right, y down and z forward.
///
/// With a table the camera looks down from 25° to 70° of elevation; otherwise from anywhere.
pub fn sample_camera(scene: &Scene, rng: &mut impl Rng) -> Isometry3<f64> {
    let distance = rng.random_range(CAMERA_DISTANCE_M);
    let azimuth = rng.random::<f64>() * TAU;
    let elevation = if scene.table_plane {
        rng.random_range(25f64.to_radians()..70f64.to_radians())
    } else {
        rng.random_range(-60f64.to_radians()..80f64.to_radians())
    };
    let eye = scene.centre
        + distance
            * Vector3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            );
    let jitter = Vector3::new(
        rng.random_range(-0.03..0.03),
        rng.random_range(-0.03..0.03),
        rng.random_range(-0.02..0.02),
    );
    let roll = rng.random_range(-0.2..0.2);
    camera_looking_at(eye, scene.centre + jitter, roll)
}

/// `cam_from_world` of a camera at `eye` looking at `aim` (x right, y down, z forward; the world's
/// z is up), turned by `roll` radians about its axis. Looking straight down, its x is the world's.
pub(crate) fn camera_looking_at(eye: Point3<f64>, aim: Point3<f64>, roll: f64) -> Isometry3<f64> {
    let forward = (aim - eye).normalize();
    let right = forward
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::x);
    let down = forward.cross(&right);
    let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), roll);
    let world_from_cam_rot =
        Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward])) * roll;
    let world_from_cam = Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&world_from_cam_rot),
    );
    world_from_cam.inverse()
}

/// A random light in the camera frame: from above and in front, with some ambient light.
pub(crate) fn sample_light(rng: &mut impl Rng) -> Light {
    let direction = Vector3::new(
        rng.random_range(-0.6f32..0.6),
        rng.random_range(0.1f32..0.9),
        1.0,
    );
    let ambient = rng.random_range(0.3f32..0.5);
    Light {
        direction_cam: direction.normalize(),
        ambient,
        diffuse: rng.random_range(0.45f32..0.65).min(1.0 - ambient + 0.2),
    }
}

/// Colours of a procedural background: a table and a wall, fixed per video.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct BackgroundStyle {
    table: [f32; 3],
    table_alt: [f32; 3],
    wall_low: [f32; 3],
    wall_high: [f32; 3],
    tile_m: f64,
    checker: bool,
}

impl BackgroundStyle {
    pub(crate) fn sample(rng: &mut impl Rng) -> Self {
        let table = TABLE_COLOURS[rng.random_range(0..TABLE_COLOURS.len())];
        let mut colour = |lo: f32, hi: f32| [0; 3].map(|_| rng.random_range(lo..hi));
        let tint = colour(0.85, 1.0);
        let table = [0, 1, 2].map(|k| table[k] * tint[k]);
        let table_alt = table.map(|c| c * 0.82);
        let (wall_low, wall_high) = (colour(0.2, 0.6), colour(0.5, 0.95));
        BackgroundStyle {
            table,
            table_alt,
            wall_low,
            wall_high,
            tile_m: rng.random_range(0.04..0.15),
            checker: rng.random_bool(0.5),
        }
    }
}

/// Table tops: light and dark wood, grey, white, green felt and blue laminate.
const TABLE_COLOURS: [[f32; 3]; 6] = [
    [0.72, 0.55, 0.36],
    [0.45, 0.3, 0.18],
    [0.55, 0.55, 0.55],
    [0.85, 0.85, 0.82],
    [0.25, 0.45, 0.3],
    [0.35, 0.45, 0.6],
];

/// Half size of the square table around the scene centre, in metres.
const TABLE_HALF_M: f64 = 0.7;

/// One background pixel: its colour, and its depth in metres (0 where nothing is measured).
pub(crate) struct BackgroundPixel {
    pub(crate) rgb: [f32; 3],
    pub(crate) depth_m: f32,
}

/// The procedural background seen through pixel (u, v): the table where the ray hits it, else a wall
/// whose colour depends on the ray's direction, so that a video's frames share their surroundings.
pub(crate) fn background_pixel(
    style: &BackgroundStyle,
    scene: &Scene,
    world_from_cam: &Isometry3<f64>,
    intrinsics: &Intrinsics,
    light: &Light,
    u: usize,
    v: usize,
) -> BackgroundPixel {
    let ray_cam = Vector3::new(
        (u as f64 - intrinsics.cx) / intrinsics.fx,
        (v as f64 - intrinsics.cy) / intrinsics.fy,
        1.0,
    );
    let ray = world_from_cam.rotation * ray_cam;
    let eye = world_from_cam.translation.vector;
    if scene.table_plane && ray.z < -1e-6 {
        // The ray's camera z grows by 1 per unit of `t`, so `t` is the depth.
        let t = -eye.z / ray.z;
        let hit = eye + ray * t;
        let local = hit.xy() - scene.centre.coords.xy();
        if local.x.abs() < TABLE_HALF_M && local.y.abs() < TABLE_HALF_M {
            let up_cam = world_from_cam.rotation.inverse() * Vector3::z();
            let lit = light.ambient
                + light.diffuse * (-(up_cam.cast::<f32>()).dot(&light.direction_cam)).max(0.0);
            let base = if style.checker {
                let (i, j) = (
                    (local.x / style.tile_m).floor() as i64,
                    (local.y / style.tile_m).floor() as i64,
                );
                if (i + j) % 2 == 0 {
                    style.table
                } else {
                    style.table_alt
                }
            } else {
                let grain = 0.5 + 0.5 * (local.x * 45.0 + 2.0 * (local.y * 7.0).sin()).sin() as f32;
                [0, 1, 2]
                    .map(|k| style.table_alt[k] + (style.table[k] - style.table_alt[k]) * grain)
            };
            return BackgroundPixel {
                rgb: base.map(|c| c * lit),
                depth_m: t as f32,
            };
        }
    }
    let dir = Unit::new_normalize(ray);
    let height = (0.5 + 0.5 * dir.z) as f32;
    let azimuth = dir.y.atan2(dir.x);
    let panel = 0.9 + 0.1 * ((azimuth * 6.0).sin() * (dir.z * 9.0).cos()) as f32;
    let rgb = [0, 1, 2]
        .map(|k| (style.wall_low[k] + (style.wall_high[k] - style.wall_low[k]) * height) * panel);
    BackgroundPixel { rgb, depth_m: 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn objects_per_frame_parses_inclusive_ranges() {
        let r: ObjectsPerFrame = "3..6".parse().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((r.min(), r.max()), (3, 6));
        assert_eq!(r.to_string(), "3..6");
        let r: ObjectsPerFrame = "2..=2".parse().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((r.min(), r.max()), (2, 2));
        let r: ObjectsPerFrame = "4".parse().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((r.min(), r.max()), (4, 4));
        for bad in ["0..3", "5..2", "1..22", "a..b", ""] {
            assert!(bad.parse::<ObjectsPerFrame>().is_err(), "`{bad}` parsed");
        }
    }

    #[test]
    fn class_subsets_parse_and_scenes_draw_only_from_them() {
        let subset: ClassSubset = "2, 004_sugar_box,13"
            .parse()
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(subset.classes(), vec![ClassId(2), ClassId(3), ClassId(13)]);
        assert_eq!(subset.to_string(), "2,3,13");
        assert_eq!("all".parse::<ClassSubset>().ok(), Some(ClassSubset::all()));
        assert_eq!(ClassSubset::all().len(), NUM_OBJECTS);
        for bad in ["", "0", "22", "2,nope", "2,,4"] {
            assert!(bad.parse::<ClassSubset>().is_err(), "`{bad}` parsed");
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let options = SceneOptions {
            objects_per_frame: ObjectsPerFrame::new(2, 5).unwrap_or_else(|e| panic!("{e}")),
            classes: subset,
            table_plane: true,
        };
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..30 {
            let scene = sample_scene(&options, &mut rng);
            // At most the subset's size, since classes within a scene are distinct.
            assert!((2..=3).contains(&scene.objects.len()));
            seen.extend(scene.objects.iter().map(|(c, _)| c.0));
        }
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![2, 3, 13]);
    }

    #[test]
    fn table_scenes_rest_on_the_plane_and_cameras_look_at_them() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let options = SceneOptions {
            objects_per_frame: ObjectsPerFrame::new(3, 6).unwrap_or_else(|e| panic!("{e}")),
            classes: ClassSubset::all(),
            table_plane: true,
        };
        for _ in 0..20 {
            let scene = sample_scene(&options, &mut rng);
            assert!((3..=6).contains(&scene.objects.len()));
            for (class, pose) in &scene.objects {
                let lowest = object_mesh(*class)
                    .map(|m| {
                        m.positions
                            .iter()
                            .map(|p| (pose * p.cast::<f64>()).z)
                            .fold(f64::INFINITY, f64::min)
                    })
                    .unwrap_or(f64::NAN);
                assert!(lowest.abs() < 1e-6, "{class:?} rests at z = {lowest}");
            }
            let cam_from_world = sample_camera(&scene, &mut rng);
            let centre = cam_from_world * scene.centre;
            assert!(
                CAMERA_DISTANCE_M.start - 0.05 < centre.z
                    && centre.z < CAMERA_DISTANCE_M.end + 0.05
            );
            assert!(
                centre.x.abs() < 0.05 && centre.y.abs() < 0.05,
                "centre {centre:?}"
            );
        }
    }
}
