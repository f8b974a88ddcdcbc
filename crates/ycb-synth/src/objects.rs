//! The 21 procedural stand-ins for the YCB-Video objects: their meshes, surface samples and textures.
//!
//! [`OBJECTS`] has one entry per object, in class-id order, with its shape and its texture side by
//! side; the shapes and textures particular to one object follow the table, object by object, and
//! the parts shared by several (cans, printed boxes, clamps, lettering) come last.
//!
//! Each mesh is assembled from primitives, centred on its bounding box and scaled per axis so that
//! 2·max|coordinate| equals the dataset's extents. The bowl keeps equal x and y scales so that it stays
//! a solid of revolution.

use std::f32::consts::PI;
use std::sync::OnceLock;

use frames::ClassId;
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use ycb_data::{CLASS_NAMES, EXTENTS_M, NUM_OBJECTS, object_classes};

use crate::mesh::{Mesh, MeshBuilder, cuboid, cylinder, extrude, lathe, tube};

/// Number of surface samples per model in `points.xyz`.
pub const POINTS_PER_MODEL: usize = 2620;

/// Segments around the axis of the larger solids of revolution.
const ROUND_SEGMENTS: usize = 48;
/// Segments around small tubes and handles.
const TUBE_SEGMENTS: usize = 16;

/// The mesh standing in for `class`, or `None` for background and ids outside 1..=21.
///
/// Meshes are built once and shared.
pub fn object_mesh(class: ClassId) -> Option<&'static Mesh> {
    static MESHES: OnceLock<Vec<Mesh>> = OnceLock::new();
    let meshes = MESHES.get_or_init(|| {
        object_classes()
            .zip(&OBJECTS)
            .map(|(class, object)| build_mesh(class, object))
            .collect()
    });
    meshes.get(class.index().checked_sub(1)?)
}

/// The `points.xyz` samples of `class`: [`POINTS_PER_MODEL`] points drawn uniformly over its surface,
/// the same for every run, or `None` for background and ids outside 1..=21.
pub fn object_points(class: ClassId) -> Option<Vec<Point3<f32>>> {
    let mesh = object_mesh(class)?;
    // The sample set depends on the class alone, never on a generation seed.
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0000 + u64::from(class.0));
    Some(mesh.sample_surface(POINTS_PER_MODEL, &mut rng))
}

/// Albedo (linear RGB in 0..=1) of `class` at the model-space surface point `p`.
///
/// The five symmetric classes depend on `p` only through quantities their symmetries keep
/// (|x|, |z|, the radius); the others carry labels, stripes and lettering-like marks that make their
/// orientation visible.
pub fn albedo(class: ClassId, p: Point3<f32>) -> [f32; 3] {
    let Some(object) = class.index().checked_sub(1).and_then(|k| OBJECTS.get(k)) else {
        return [0.5, 0.5, 0.5];
    };
    let e = EXTENTS_M[class.index()];
    let surface = SurfacePoint {
        p,
        h: [e[0] as f32 / 2.0, e[1] as f32 / 2.0, e[2] as f32 / 2.0],
        seed: u32::from(class.0),
    };
    match object.texture {
        Texture::Can { body, stripe, ink } => can_texture(surface, body, stripe, ink),
        Texture::PrintedBox { base, logo, ink } => box_texture(surface, base, logo, ink),
        Texture::Painted(paint) => paint(surface),
    }
}

/// Linear RGB in 0..=1.
type Rgb = [f32; 3];

/// One object: how its raw shape is built, how that is fitted to the dataset's extents, and how its
/// surface is painted.
struct ObjectSpec {
    /// The YCB-Video name, checked at compile time against [`CLASS_NAMES`].
    name: &'static str,
    shape: Shape,
    fit: ExtentFit,
    texture: Texture,
}

/// The raw, unscaled shape of an object, in metres.
enum Shape {
    /// A can with bevelled rims ([`can`]).
    Can { radius_m: f32, height_m: f32 },
    /// A box of exactly the dataset's extents.
    Cuboid,
    /// A clamp whose cross bar is twice `bar_half_width_m` wide ([`clamp`]).
    Clamp { bar_half_width_m: f32 },
    /// Built by a function of the object's own.
    Built(fn() -> MeshBuilder),
}

/// How a raw shape is scaled to the dataset's extents.
enum ExtentFit {
    /// Every axis by its own factor.
    PerAxis,
    /// x and y by one factor (their extent-weighted mean), so that a solid of revolution about z
    /// stays one; its x and y extents then match the dataset's only roughly.
    RoundAboutZ,
}

/// How an object's surface is painted.
enum Texture {
    /// A can or bottle body ([`can_texture`]).
    Can { body: Rgb, stripe: Rgb, ink: Rgb },
    /// A printed box ([`box_texture`]).
    PrintedBox { base: Rgb, logo: Rgb, ink: Rgb },
    /// Painted by a function of the object's own.
    Painted(fn(SurfacePoint) -> Rgb),
}

/// A model-space surface point of an object, with what its texture may depend on besides.
#[derive(Clone, Copy)]
struct SurfacePoint {
    /// The point, in metres.
    p: Point3<f32>,
    /// Half the object's extents from the dataset, in metres.
    h: [f32; 3],
    /// The class id, which seeds the object's lettering and specks.
    seed: u32,
}

/// The 21 objects in class-id order: entry k is class k + 1.
const OBJECTS: [ObjectSpec; NUM_OBJECTS] = [
    ObjectSpec {
        name: "002_master_chef_can",
        shape: Shape::Can {
            radius_m: 0.0525,
            height_m: 0.147,
        },
        fit: ExtentFit::PerAxis,
        texture: Texture::Can {
            body: [0.12, 0.28, 0.7],
            stripe: [0.95, 0.8, 0.15],
            ink: [0.97, 0.97, 0.95],
        },
    },
    ObjectSpec {
        name: "003_cracker_box",
        shape: Shape::Cuboid,
        fit: ExtentFit::PerAxis,
        texture: Texture::PrintedBox {
            base: [0.8, 0.15, 0.1],
            logo: [0.98, 0.85, 0.2],
            ink: [0.98, 0.98, 0.98],
        },
    },
    ObjectSpec {
        name: "004_sugar_box",
        shape: Shape::Cuboid,
        fit: ExtentFit::PerAxis,
        texture: Texture::PrintedBox {
            base: [0.95, 0.88, 0.35],
            logo: [0.8, 0.12, 0.1],
            ink: [0.15, 0.15, 0.15],
        },
    },
    ObjectSpec {
        name: "005_tomato_soup_can",
        shape: Shape::Can {
            radius_m: 0.034,
            height_m: 0.1185,
        },
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(tomato_soup_can_albedo),
    },
    ObjectSpec {
        name: "006_mustard_bottle",
        shape: Shape::Built(mustard_bottle_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(mustard_bottle_albedo),
    },
    ObjectSpec {
        name: "007_tuna_fish_can",
        shape: Shape::Can {
            radius_m: 0.043,
            height_m: 0.042,
        },
        fit: ExtentFit::PerAxis,
        texture: Texture::Can {
            body: [0.92, 0.82, 0.25],
            stripe: [0.15, 0.45, 0.2],
            ink: [0.1, 0.2, 0.6],
        },
    },
    ObjectSpec {
        name: "008_pudding_box",
        shape: Shape::Cuboid,
        fit: ExtentFit::PerAxis,
        texture: Texture::PrintedBox {
            base: [0.5, 0.32, 0.18],
            logo: [0.95, 0.95, 0.9],
            ink: [0.95, 0.85, 0.4],
        },
    },
    ObjectSpec {
        name: "009_gelatin_box",
        shape: Shape::Cuboid,
        fit: ExtentFit::PerAxis,
        texture: Texture::PrintedBox {
            base: [0.85, 0.25, 0.35],
            logo: [0.98, 0.98, 0.98],
            ink: [0.2, 0.1, 0.4],
        },
    },
    ObjectSpec {
        name: "010_potted_meat_can",
        shape: Shape::Built(potted_meat_can_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Can {
            body: [0.2, 0.3, 0.75],
            stripe: [0.95, 0.85, 0.2],
            ink: [0.95, 0.95, 0.95],
        },
    },
    ObjectSpec {
        name: "011_banana",
        shape: Shape::Built(banana_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(banana_albedo),
    },
    ObjectSpec {
        name: "019_pitcher_base",
        shape: Shape::Built(pitcher_base_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(pitcher_base_albedo),
    },
    ObjectSpec {
        name: "021_bleach_cleanser",
        shape: Shape::Built(bleach_cleanser_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(bleach_cleanser_albedo),
    },
    ObjectSpec {
        name: "024_bowl",
        shape: Shape::Built(bowl_shape),
        fit: ExtentFit::RoundAboutZ,
        texture: Texture::Painted(bowl_albedo),
    },
    ObjectSpec {
        name: "025_mug",
        shape: Shape::Built(mug_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(mug_albedo),
    },
    ObjectSpec {
        name: "035_power_drill",
        shape: Shape::Built(power_drill_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(power_drill_albedo),
    },
    ObjectSpec {
        name: "036_wood_block",
        shape: Shape::Cuboid,
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(wood_block_albedo),
    },
    ObjectSpec {
        name: "037_scissors",
        shape: Shape::Built(scissors_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(scissors_albedo),
    },
    ObjectSpec {
        name: "040_large_marker",
        shape: Shape::Built(large_marker_shape),
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(large_marker_albedo),
    },
    ObjectSpec {
        name: "051_large_clamp",
        shape: Shape::Clamp {
            bar_half_width_m: 0.065,
        },
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(clamp_albedo),
    },
    ObjectSpec {
        name: "052_extra_large_clamp",
        shape: Shape::Clamp {
            bar_half_width_m: 0.1,
        },
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(clamp_albedo),
    },
    ObjectSpec {
        name: "061_foam_brick",
        shape: Shape::Cuboid,
        fit: ExtentFit::PerAxis,
        texture: Texture::Painted(foam_brick_albedo),
    },
];

// Entry k of the table is class k + 1: the names must follow the class table.
const _: () = {
    let mut k = 0;
    while k < NUM_OBJECTS {
        assert!(
            same_str(OBJECTS[k].name, CLASS_NAMES[k + 1]),
            "OBJECTS is not in class-id order"
        );
        k += 1;
    }
};

const fn same_str(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// The raw shape of `class`, centred on its bounding box and scaled to the dataset's extents.
fn build_mesh(class: ClassId, object: &ObjectSpec) -> Mesh {
    let extents_m = EXTENTS_M[class.index()];
    let raw = match object.shape {
        Shape::Can { radius_m, height_m } => can(radius_m, height_m),
        Shape::Cuboid => cuboid(extents_m.map(|e| e as f32 / 2.0)),
        Shape::Clamp { bar_half_width_m } => clamp(bar_half_width_m),
        Shape::Built(build) => build(),
    };
    let (lo, hi) = raw.bounds();
    let centre = (lo.coords + hi.coords) / 2.0;
    let size = hi - lo;
    let extents = extents_m.map(|e| e as f32);
    let mut s = [0.0f32; 3];
    for axis in 0..3 {
        s[axis] = extents[axis] / size[axis];
    }
    match object.fit {
        ExtentFit::PerAxis => {}
        ExtentFit::RoundAboutZ => {
            let mean = (s[0] * size[0] + s[1] * size[1]) / (size[0] + size[1]);
            s[0] = mean;
            s[1] = mean;
        }
    }
    let linear = scale(s[0], s[1], s[2]);
    raw.transformed(linear, -(linear * centre)).finish()
}

// The shapes and textures of single objects, in class-id order. An object missing here is built
// and painted from the shared parts below alone.

// 005_tomato_soup_can: a red upper half.

fn tomato_soup_can_albedo(s: SurfacePoint) -> Rgb {
    let base = if s.p.z > 0.0 {
        [0.8, 0.1, 0.08]
    } else {
        [0.95, 0.95, 0.92]
    };
    can_texture(s, base, [0.85, 0.7, 0.25], [0.1, 0.1, 0.1])
}

// 006_mustard_bottle

fn mustard_bottle_shape() -> MeshBuilder {
    let mut body = lathe(
        &[
            [0.0, 0.0],
            [0.045, 0.0],
            [0.045, 0.0],
            [0.048, 0.02],
            [0.048, 0.11],
            [0.04, 0.15],
            [0.018, 0.17],
            [0.018, 0.17],
            [0.016, 0.2],
            [0.0, 0.2],
        ],
        ROUND_SEGMENTS,
    )
    .transformed(scale(1.0, 0.72, 1.0), Vector3::zeros());
    let nozzle = cylinder(0.006, 0.0, 0.03, TUBE_SEGMENTS)
        .transformed(rot_y(0.6), Vector3::new(0.006, 0.0, 0.19));
    body.append(nozzle);
    body
}

fn mustard_bottle_albedo(s: SurfacePoint) -> Rgb {
    if s.p.z > 0.55 * s.h[2] {
        [0.85, 0.15, 0.1]
    } else {
        can_texture(s, [0.95, 0.8, 0.1], [0.85, 0.15, 0.1], [0.1, 0.1, 0.1])
    }
}

// 010_potted_meat_can: a rounded box with a tab on its lid, painted as a can.

fn potted_meat_can_shape() -> MeshBuilder {
    let mut b = extrude(&rounded_rect(0.053, 0.03, 0.012), -0.045, 0.04);
    b.append(cuboid([0.012, 0.004, 0.003]).translated(Vector3::new(0.035, 0.0, 0.042)));
    b
}

// 011_banana

fn banana_shape() -> MeshBuilder {
    let n = 40;
    let (radius, half_angle) = (0.1f32, 1.5f32);
    let centres: Vec<Point3<f32>> = (0..n)
        .map(|i| {
            let a = -half_angle + 2.0 * half_angle * i as f32 / (n - 1) as f32;
            Point3::new(radius * a.cos(), radius * a.sin(), 0.0)
        })
        .collect();
    let half_sizes: Vec<[f32; 2]> = (0..n)
        .map(|i| {
            let s = i as f32 / (n - 1) as f32;
            let w = 0.019 * (PI * (0.06 + 0.88 * s)).sin().powf(0.6);
            [w, 0.9 * w]
        })
        .collect();
    let mut b = tube(&centres, &half_sizes, Vector3::z(), TUBE_SEGMENTS, false);
    let tip = centres[n - 1];
    let stalk = [tip, tip + Vector3::new(-0.012, 0.012, 0.0)];
    b.append(tube(&stalk, &[[0.004, 0.004]; 2], Vector3::z(), 8, false));
    b
}

fn banana_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    let stalk_end = p.y > 0.8 * h[1] || p.y < -0.93 * h[1];
    let speck =
        hash3(cell(p.x, 0.008), cell(p.y, 0.008), cell(p.z, 0.008), seed).is_multiple_of(23);
    if stalk_end || speck {
        [0.35, 0.25, 0.1]
    } else if p.x < -0.2 * h[0] && p.z > 0.0 {
        [0.75, 0.8, 0.25]
    } else {
        [0.95, 0.85, 0.2]
    }
}

// 019_pitcher_base

fn pitcher_base_shape() -> MeshBuilder {
    let mut b = lathe(
        &[
            [0.0, 0.0],
            [0.066, 0.0],
            [0.066, 0.0],
            [0.073, 0.05],
            [0.075, 0.12],
            [0.068, 0.2],
            [0.056, 0.25],
            [0.058, 0.262],
            [0.058, 0.262],
            [0.052, 0.262],
            [0.052, 0.262],
            [0.0, 0.255],
        ],
        ROUND_SEGMENTS,
    );
    let handle = arc_xz([-0.065, 0.15], [0.05, 0.085], PI / 2.0, 1.5 * PI, 20);
    b.append(tube(
        &handle,
        &[[0.012, 0.018]; 20],
        Vector3::y(),
        TUBE_SEGMENTS,
        false,
    ));
    b.append(
        cylinder(0.02, 0.0, 0.04, TUBE_SEGMENTS)
            .transformed(rot_y(1.0), Vector3::new(0.045, 0.0, 0.235)),
    );
    b
}

fn pitcher_base_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, seed, .. } = s;
    let band = (p.z * 40.0).rem_euclid(1.0) < 0.3;
    if p.y < 0.0 && band {
        [0.95, 0.95, 0.95]
    } else if p.y > 0.0 && p.x > 0.0 && glyphs(p.y, p.z, 0.01, seed) {
        [0.05, 0.1, 0.3]
    } else {
        [0.25, 0.45, 0.8]
    }
}

// 021_bleach_cleanser

fn bleach_cleanser_shape() -> MeshBuilder {
    let mut b = lathe(
        &[
            [0.0, 0.0],
            [0.05, 0.0],
            [0.05, 0.0],
            [0.055, 0.02],
            [0.055, 0.18],
            [0.045, 0.22],
            [0.02, 0.245],
            [0.02, 0.245],
            [0.018, 0.245],
            [0.018, 0.245],
            [0.018, 0.275],
            [0.018, 0.275],
            [0.0, 0.275],
        ],
        ROUND_SEGMENTS,
    )
    .transformed(scale(1.0, 0.66, 1.0), Vector3::zeros());
    b.append(
        cylinder(0.006, 0.0, 0.03, TUBE_SEGMENTS)
            .transformed(rot_y(PI / 2.0), Vector3::new(0.012, 0.0, 0.266)),
    );
    b
}

fn bleach_cleanser_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    if p.z > 0.72 * h[2] {
        [0.15, 0.3, 0.8]
    } else if p.x > 0.0 && p.z.abs() < 0.4 * h[2] {
        if glyphs(p.y, p.z, 0.008, seed) {
            [0.95, 0.95, 0.95]
        } else {
            [0.15, 0.35, 0.8]
        }
    } else {
        [0.92, 0.92, 0.9]
    }
}

// 024_bowl: a solid of revolution about z, fitted with ExtentFit::RoundAboutZ.

fn bowl_shape() -> MeshBuilder {
    lathe(
        &[
            [0.0, 0.0],
            [0.045, 0.0],
            [0.06, 0.004],
            [0.075, 0.025],
            [0.081, 0.06],
            [0.081, 0.06],
            [0.077, 0.061],
            [0.077, 0.061],
            [0.071, 0.03],
            [0.055, 0.009],
            [0.0, 0.007],
        ],
        ROUND_SEGMENTS,
    )
}

/// Two rings, so the bowl's texture is as round as its shape.
fn bowl_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, .. } = s;
    let r = p.x.hypot(p.y) / h[0];
    if (0.45..0.52).contains(&r) || (0.9..0.95).contains(&r) {
        [0.95, 0.9, 0.85]
    } else {
        [0.8, 0.2, 0.15]
    }
}

// 025_mug

fn mug_shape() -> MeshBuilder {
    let mut b = lathe(
        &[
            [0.0, 0.0],
            [0.04, 0.0],
            [0.04, 0.0],
            [0.041, 0.085],
            [0.041, 0.085],
            [0.037, 0.085],
            [0.037, 0.085],
            [0.036, 0.008],
            [0.036, 0.008],
            [0.0, 0.008],
        ],
        ROUND_SEGMENTS,
    );
    let handle = arc_xz([0.039, 0.042], [0.034, 0.028], -PI / 2.0, PI / 2.0, 20);
    b.append(tube(
        &handle,
        &[[0.006, 0.008]; 20],
        Vector3::y(),
        TUBE_SEGMENTS,
        false,
    ));
    b
}

fn mug_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    let theta = p.y.atan2(p.x);
    if theta.abs() > 2.0 && p.z.abs() < 0.35 * h[2] && glyphs(theta * 0.04, p.z, 0.007, seed) {
        [0.98, 0.98, 0.98]
    } else if p.z > 0.75 * h[2] && theta > 0.0 {
        [0.95, 0.9, 0.2]
    } else {
        [0.75, 0.1, 0.1]
    }
}

// 035_power_drill

fn power_drill_shape() -> MeshBuilder {
    // The body's lathe axis z is turned onto x.
    let along_x = rot_y(PI / 2.0);
    let mut b = cylinder(0.028, -0.09, 0.07, ROUND_SEGMENTS)
        .transformed(along_x, Vector3::new(0.0, 0.06, 0.0));
    b.append(
        cylinder(0.012, 0.07, 0.11, TUBE_SEGMENTS)
            .transformed(along_x, Vector3::new(0.0, 0.06, 0.0)),
    );
    b.append(
        cuboid([0.02, 0.06, 0.022]).transformed(rot_z(-0.25), Vector3::new(-0.035, -0.01, 0.0)),
    );
    b.append(cuboid([0.045, 0.02, 0.03]).translated(Vector3::new(-0.045, -0.085, 0.0)));
    b
}

fn power_drill_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    if p.y > 0.1 * h[1] {
        if p.x > 0.65 * h[0] {
            [0.6, 0.6, 0.62]
        } else if p.z > 0.0 && glyphs(p.x, p.y, 0.009, seed) {
            [0.95, 0.95, 0.95]
        } else {
            [0.1, 0.5, 0.6]
        }
    } else if p.y < -0.55 * h[1] && p.x > 0.0 {
        [0.8, 0.15, 0.1]
    } else {
        [0.12, 0.12, 0.12]
    }
}

// 036_wood_block: a cuboid.

/// Grain from |x|, |y| and |z| alone, so that the block's symmetries keep it.
fn wood_block_albedo(s: SurfacePoint) -> Rgb {
    let p = s.p;
    let (ax, ay, az) = (p.x.abs(), p.y.abs(), p.z.abs());
    let grain = (90.0 * (ax + 0.6 * ay) + 12.0 * (az * 20.0).sin()).sin();
    let shade = 0.85 + 0.12 * grain;
    [0.78 * shade, 0.6 * shade, 0.38 * shade]
}

// 037_scissors

fn scissors_shape() -> MeshBuilder {
    let mut b = extrude(
        &[[-0.009, 0.0], [0.006, 0.0], [0.002, 0.13], [-0.002, 0.13]],
        -0.002,
        0.002,
    );
    b.append(
        extrude(
            &[[-0.006, 0.0], [0.009, 0.0], [0.003, 0.125], [0.0, 0.125]],
            -0.002,
            0.002,
        )
        .transformed(rot_z(0.06), Vector3::new(0.0, 0.0, 0.003)),
    );
    b.append(cylinder(0.007, -0.005, 0.005, TUBE_SEGMENTS));
    let ring_a = loop_xy([-0.026, -0.045], [0.02, 0.03], 24);
    let ring_b = loop_xy([0.022, -0.04], [0.017, 0.017], 24);
    b.append(tube(&ring_a, &[[0.004, 0.007]; 24], Vector3::z(), 8, true));
    b.append(tube(&ring_b, &[[0.004, 0.007]; 24], Vector3::z(), 8, true));
    b.append(cuboid([0.004, 0.012, 0.006]).translated(Vector3::new(-0.012, -0.012, 0.0)));
    b.append(cuboid([0.004, 0.012, 0.006]).translated(Vector3::new(0.012, -0.014, 0.0)));
    b
}

fn scissors_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    if p.y < -0.1 * h[1] {
        if p.x < 0.0 {
            [0.1, 0.2, 0.7]
        } else {
            [0.9, 0.45, 0.1]
        }
    } else if p.z > 0.0 && p.x < 0.0 && glyphs(p.x, p.y, 0.004, seed) {
        [0.25, 0.25, 0.25]
    } else {
        [0.75, 0.75, 0.78]
    }
}

// 040_large_marker

fn large_marker_shape() -> MeshBuilder {
    lathe(
        &[
            [0.0, -0.062],
            [0.004, -0.058],
            [0.004, -0.058],
            [0.0095, -0.05],
            [0.0095, -0.05],
            [0.0095, 0.03],
            [0.0095, 0.03],
            [0.0105, 0.03],
            [0.0105, 0.03],
            [0.0105, 0.062],
            [0.0105, 0.062],
            [0.0, 0.062],
        ],
        TUBE_SEGMENTS * 2,
    )
    // The lathe axis z is turned onto y.
    .transformed(rot_x(-PI / 2.0), Vector3::zeros())
}

fn large_marker_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    if p.y > 0.45 * h[1] {
        [0.1, 0.25, 0.85]
    } else if p.y < -0.85 * h[1] {
        [0.05, 0.05, 0.05]
    } else if p.z > 0.0 && glyphs(p.y, p.x, 0.004, seed) {
        [0.1, 0.1, 0.1]
    } else {
        [0.95, 0.95, 0.95]
    }
}

// 061_foam_brick: a cuboid.

/// Pores hashed from |x|, |y| and |z|, so that the brick's symmetries keep them.
fn foam_brick_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, seed, .. } = s;
    let pore = hash3(
        cell(p.x.abs(), 0.004),
        cell(p.y.abs(), 0.004),
        cell(p.z.abs(), 0.004),
        seed,
    )
    .is_multiple_of(7);
    if pore {
        [0.6, 0.12, 0.1]
    } else {
        [0.88, 0.22, 0.15]
    }
}

// Shared shapes: cans, clamps and the helpers of the shapes above.

fn rot_x(angle: f32) -> Matrix3<f32> {
    *Rotation3::from_axis_angle(&Vector3::x_axis(), angle).matrix()
}

fn rot_y(angle: f32) -> Matrix3<f32> {
    *Rotation3::from_axis_angle(&Vector3::y_axis(), angle).matrix()
}

fn rot_z(angle: f32) -> Matrix3<f32> {
    *Rotation3::from_axis_angle(&Vector3::z_axis(), angle).matrix()
}

fn scale(x: f32, y: f32, z: f32) -> Matrix3<f32> {
    Matrix3::from_diagonal(&Vector3::new(x, y, z))
}

/// A can: a cylinder with bevelled rims, centred on the origin.
fn can(r: f32, h: f32) -> MeshBuilder {
    let (z0, z1, bevel) = (-h / 2.0, h / 2.0, 0.004f32.min(h / 8.0));
    lathe(
        &[
            [0.0, z0],
            [r - bevel, z0],
            [r - bevel, z0],
            [r, z0 + bevel],
            [r, z0 + bevel],
            [r, z1 - bevel],
            [r, z1 - bevel],
            [r - bevel, z1],
            [r - bevel, z1],
            [0.0, z1],
        ],
        ROUND_SEGMENTS,
    )
}

/// Points of a planar arc in the x–z plane (y = 0) around `centre`, from angle `a0` to `a1`.
fn arc_xz(centre: [f32; 2], radii: [f32; 2], a0: f32, a1: f32, n: usize) -> Vec<Point3<f32>> {
    (0..n)
        .map(|i| {
            let a = a0 + (a1 - a0) * i as f32 / (n - 1) as f32;
            Point3::new(
                centre[0] + radii[0] * a.cos(),
                0.0,
                centre[1] + radii[1] * a.sin(),
            )
        })
        .collect()
}

/// A closed ellipse in the x–y plane, for scissor handles.
fn loop_xy(centre: [f32; 2], radii: [f32; 2], n: usize) -> Vec<Point3<f32>> {
    (0..n)
        .map(|i| {
            let a = std::f32::consts::TAU * i as f32 / n as f32;
            Point3::new(
                centre[0] + radii[0] * a.cos(),
                centre[1] + radii[1] * a.sin(),
                0.0,
            )
        })
        .collect()
}

/// A rounded rectangle (counter-clockwise) with half sizes `hx`, `hy` and corner radius `r`.
fn rounded_rect(hx: f32, hy: f32, r: f32) -> Vec<[f32; 2]> {
    let corners = [
        (hx - r, -hy + r, -PI / 2.0),
        (hx - r, hy - r, 0.0),
        (-hx + r, hy - r, PI / 2.0),
        (-hx + r, -hy + r, PI),
    ];
    let mut polygon = Vec::new();
    for (cx, cy, start) in corners {
        for k in 0..=6 {
            let a = start + (PI / 2.0) * k as f32 / 6.0;
            polygon.push([cx + r * a.cos(), cy + r * a.sin()]);
        }
    }
    polygon
}

/// A clamp: a cross bar with two jaws and a screw with a handle, mirror-symmetric in x and in z,
/// so that a half turn about y maps it onto itself.
fn clamp(bar_half_x: f32) -> MeshBuilder {
    let mut b = cuboid([bar_half_x, 0.012, 0.018]).translated(Vector3::new(0.0, 0.075, 0.0));
    for side in [-1.0f32, 1.0] {
        b.append(cuboid([0.011, 0.045, 0.018]).translated(Vector3::new(
            side * (bar_half_x - 0.011),
            0.035,
            0.0,
        )));
    }
    // The screw runs along y: a half turn about x maps the lathe axis z onto y.
    let screw =
        cylinder(0.006, -0.02, 0.07, TUBE_SEGMENTS).transformed(rot_x(-PI / 2.0), Vector3::zeros());
    let handle = cylinder(0.013, -0.09, -0.02, TUBE_SEGMENTS)
        .transformed(rot_x(-PI / 2.0), Vector3::zeros());
    b.append(screw).append(handle);
    b
}

/// The clamps' texture: mirror-symmetric in x (through |x|) and free of z, so that a half turn
/// about y keeps it, as it keeps their shape.
fn clamp_albedo(s: SurfacePoint) -> Rgb {
    let SurfacePoint { p, h, .. } = s;
    let ax = p.x.abs();
    if p.y < 0.0 && ax < 0.25 * h[0] {
        [0.08, 0.08, 0.08]
    } else if ax < 0.1 * h[0] {
        [0.7, 0.7, 0.72]
    } else {
        [0.95, 0.55, 0.1]
    }
}

// Shared textures: cans, printed boxes, and the hashing behind lettering and specks.

/// A can or bottle body: metal lids with an off-centre mark, a label band with a vertical stripe on one
/// side and lettering on the other.
fn can_texture(s: SurfacePoint, body: Rgb, stripe: Rgb, ink: Rgb) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    let radius = h[0].max(h[1]);
    let (theta, r) = (p.y.atan2(p.x), p.x.hypot(p.y));
    let on_lid = p.z.abs() > h[2] - 0.002 && r < radius - 0.003;
    if on_lid {
        let mark = (p.x - 0.45 * radius).powi(2) + p.y.powi(2) < (0.18 * radius).powi(2);
        return if mark {
            [0.2, 0.2, 0.22]
        } else {
            [0.72, 0.72, 0.75]
        };
    }
    if p.z.abs() > 0.85 * h[2] {
        return [0.65, 0.65, 0.68];
    }
    if (2.0..2.7).contains(&theta) {
        return stripe;
    }
    if theta.abs() < 1.2 && p.z.abs() < 0.35 * h[2] && glyphs(theta * radius, p.z, 0.008, seed) {
        return ink;
    }
    if theta < -1.5 && (p.z - 0.5 * h[2]).abs() < 0.08 * h[2] {
        return stripe;
    }
    body
}

/// A printed box: every face has its own tone, the large faces a logo patch in one corner and lettering.
fn box_texture(s: SurfacePoint, base: Rgb, logo: Rgb, ink: Rgb) -> Rgb {
    let SurfacePoint { p, h, seed } = s;
    let rel = [p.x / h[0], p.y / h[1], p.z / h[2]];
    let axis = (0..3)
        .max_by(|&a, &b| rel[a].abs().total_cmp(&rel[b].abs()))
        .unwrap_or(0);
    let positive = rel[axis] > 0.0;
    let (ua, va) = ((axis + 1) % 3, (axis + 2) % 3);
    let (u, v) = (rel[ua], rel[va]);
    let tone = 0.75 + 0.05 * (axis as f32 * 2.0 + f32::from(u8::from(positive)));
    let face_base = base.map(|c| (c * tone).min(1.0));
    let face = (axis * 2 + usize::from(positive)) as u32;
    let logo_u = if positive { -0.7..-0.1 } else { 0.15..0.75 };
    if logo_u.contains(&u) && (0.35..0.8).contains(&v) {
        return logo;
    }
    if (-0.65..0.15).contains(&v)
        && u > -0.8
        && u < 0.6
        && glyphs(p[ua], p[va], 0.009, seed * 8 + face)
    {
        return ink;
    }
    if v < -0.8 && positive {
        return logo;
    }
    face_base
}

fn cell(x: f32, size: f32) -> i32 {
    (x / size).floor() as i32
}

fn hash3(a: i32, b: i32, c: i32, seed: u32) -> u32 {
    let mut h = seed.wrapping_mul(0x9e37_79b9);
    for v in [a, b, c] {
        h ^= (v as u32).wrapping_mul(0x85eb_ca6b);
        h = h.rotate_left(13).wrapping_mul(0xc2b2_ae35);
    }
    h ^= h >> 16;
    h.wrapping_mul(0x27d4_eb2d) ^ (h >> 15)
}

/// Lettering-like marks: a grid of glyph cells (`cell` wide, 1.6·`cell` high) filled with pseudo-random
/// 3×5 bitmaps, with blank cells as word gaps.
fn glyphs(u: f32, v: f32, cell_m: f32, seed: u32) -> bool {
    let (cu, cv) = (u / cell_m, v / (1.6 * cell_m));
    let (iu, iv) = (cu.floor() as i32, cv.floor() as i32);
    let (gx, gy) = (
        ((cu - cu.floor()) * 4.0) as i32,
        ((cv - cv.floor()) * 6.0) as i32,
    );
    if gx >= 3 || gy >= 5 || hash3(iu, iv, -1, seed).is_multiple_of(5) {
        return false;
    }
    hash3(iu * 4 + gx, iv * 6 + gy, 7, seed) % 2 == 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use ycb_data::is_symmetric;

    #[test]
    fn every_object_has_a_closed_mesh_with_the_dataset_extents() {
        for class in object_classes() {
            let mesh = object_mesh(class).unwrap_or_else(|| panic!("no mesh for {class:?}"));
            assert!(mesh.signed_volume() > 0.0, "{class:?}: faces point inwards");
            let (lo, hi) = mesh.bounds();
            let e = EXTENTS_M[class.index()];
            for axis in 0..3 {
                let extent = 2.0 * lo[axis].abs().max(hi[axis].abs());
                let tolerance = if class.0 == 13 { 0.01 } else { 1e-4 };
                assert!(
                    (f64::from(extent) - e[axis]).abs() < tolerance * e[axis].max(0.01) + 1e-5,
                    "{class:?} axis {axis}: extent {extent} vs {}",
                    e[axis]
                );
            }
        }
        assert!(object_mesh(ClassId(0)).is_none());
        assert!(object_mesh(ClassId(22)).is_none());
    }

    #[test]
    fn symmetric_textures_are_invariant_under_their_symmetry() {
        let half_turn_y = |p: Point3<f32>| Point3::new(-p.x, p.y, -p.z);
        for class in object_classes().filter(|c| is_symmetric(*c)) {
            for p in object_points(class).unwrap_or_default() {
                let q = if class.0 == 13 {
                    Point3::new(-p.y, p.x, p.z)
                } else {
                    half_turn_y(p)
                };
                assert_eq!(albedo(class, p), albedo(class, q), "{class:?} at {p:?}");
            }
        }
    }

    #[test]
    fn asymmetric_textures_change_under_a_half_turn() {
        for class in object_classes().filter(|c| !is_symmetric(*c)) {
            let pts = object_points(class).unwrap_or_default();
            let changed = pts
                .iter()
                .filter(|p| albedo(class, **p) != albedo(class, Point3::new(-p.x, -p.y, p.z)))
                .count();
            assert!(
                changed * 20 > pts.len(),
                "{class:?}: only {changed} of {} samples change",
                pts.len()
            );
        }
    }
}
