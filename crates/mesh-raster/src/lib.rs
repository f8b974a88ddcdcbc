//! A CPU triangle rasteriser with a z-buffer, free of I/O and of tensors.
//!
//! One rasteriser serves two conventions of where a pixel samples the image of K
//! ([`Sampling`]): the synthetic YCB-Video renderer's, where pixel (u, v) samples the image point
//! (u, v) itself, and OpenGL's, where it samples the pixel centre (u + ½, v + ½) with the
//! top-left fill rule, the way bop_toolkit's renderers draw the depth images of the Visible
//! Surface Discrepancy (Hodaň et al., ECCVW 2016; BOP, ECCV 2018).
//!
//! - [`Pinhole`]: the projection of K, (fx·x/z + cx, fy·y/z + cy), shared by both conventions.
//! - [`ZBuffer::draw_triangle`]: one triangle into a depth buffer; each covered, nearer sample
//!   comes back as a [`Fragment`] (pixel, barycentric weights, perspective-correct depth) for the
//!   caller's own layers.
//! - [`Mesh`], [`DepthMap`] and [`render_depth`]: the depth image of a mesh at a pose, as
//!   bop_toolkit renders it for VSD.
//!
//! ```
//! use mesh_raster::{Sampling, ZBuffer};
//!
//! // Two triangles of a square whose corners sit on the centres of pixels (1, 1) and (3, 3).
//! let (a, b, c, d) = ([1.5, 1.5], [3.5, 1.5], [3.5, 3.5], [1.5, 3.5]);
//! let mut buffer = ZBuffer::new(5, 5);
//! let mut hits = vec![0; 25];
//! for t in [[a, b, c], [a, c, d]] {
//!     buffer.draw_triangle(Sampling::PixelCentres, t, [1.0, 1.0, 1.0], |f| hits[f.index] += 1);
//! }
//! // The top and left edges are in, the bottom and right ones out, the diagonal drawn once.
//! assert_eq!(hits.iter().sum::<i32>(), 4);
//! assert_eq!((hits[6], hits[7], hits[11], hits[12]), (1, 1, 1, 1));
//! ```
#![deny(missing_docs)]

mod camera;
mod depth;
mod zbuffer;

pub use camera::Pinhole;
pub use depth::{DepthMap, Mesh, MeshError, render_depth};
pub use zbuffer::{Fragment, Sampling, ZBuffer};
