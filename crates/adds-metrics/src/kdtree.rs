//! A static k-d tree over one model's points, answering nearest-neighbour distances for ADD-S.
//!
//! The tree is complete and implicitly indexed (root 1, children 2i and 2i + 1), so parents,
//! siblings and leaves are found by arithmetic. Leaves store their points in blocks of
//! [`LANES`] structure-of-arrays coordinates that the compiler turns into vector code.
//! A search starts at a leaf known to be close (the previous query's answer) and climbs until
//! the ball of the best distance lies inside the current node's cell, which usually happens a
//! few levels up; siblings on the way are searched top-down with bounding-box pruning.

use nalgebra::Point3;

/// Leaves hold at most this many points before the tree gets another level.
/// Large leaves trade vector work (about one instruction per point) for fewer unpredictable
/// branches in the climb; 128 was fastest over many different poses and models.
const MAX_LEAF_POINTS: usize = 128;

/// Points per structure-of-arrays block: one SSE register of f32.
const LANES: usize = 4;

/// A query or point padded to four lanes (the fourth is 0), so that box tests are vector code.
type Lanes = [f32; 4];

/// The larger of two values that are never NaN (every coordinate is finite or infinite); unlike
/// `f32::max` this is a single vector instruction.
fn larger(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// The smaller of two values that are never NaN.
fn smaller(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// An axis-aligned box in four lanes; the fourth lane is [0, 0] for bounding boxes and
/// [-inf, +inf] for cells, so that it never constrains anything.
#[derive(Debug, Clone, Copy)]
struct Aabb {
    lo: Lanes,
    hi: Lanes,
}

impl Aabb {
    /// The bounding box of no points: every distance to it is +inf.
    const EMPTY: Self = Self {
        lo: [f32::INFINITY, f32::INFINITY, f32::INFINITY, 0.0],
        hi: [f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY, 0.0],
    };

    /// The root's cell, all of space.
    const EVERYTHING: Self = Self {
        lo: [f32::NEG_INFINITY; 4],
        hi: [f32::INFINITY; 4],
    };

    fn around(points: &[[f32; 3]]) -> Self {
        let mut b = Self::EMPTY;
        for p in points {
            for (k, &c) in p.iter().enumerate() {
                b.lo[k] = smaller(b.lo[k], c);
                b.hi[k] = larger(b.hi[k], c);
            }
        }
        b
    }

    /// Squared distance from `q` to the box (0 inside, +inf for an empty box).
    ///
    /// Rounding is monotone and the axes are summed in [`dist_sq`]'s order, so for every point p
    /// in the box `dist_sq(q, p) >= self.dist_sq(q)` holds for the computed values too.
    #[inline]
    fn dist_sq(&self, q: Lanes) -> f32 {
        let mut gap = [0.0; 4];
        for (k, g) in gap.iter_mut().enumerate() {
            *g = larger(larger(self.lo[k] - q[k], q[k] - self.hi[k]), 0.0);
        }
        gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2]
    }

    /// Whether every point on or outside the box's faces is at least `sqrt(radius_sq)` from `q`,
    /// so that no point outside the box can beat that distance.
    ///
    /// The same monotonicity argument as for [`Aabb::dist_sq`] makes this exact in f32: a
    /// point beyond a face has a coordinate gap at least the computed gap to that face.
    #[inline]
    fn holds_ball(&self, q: Lanes, radius_sq: f32) -> bool {
        let mut margin = [0.0; 4];
        for (k, m) in margin.iter_mut().enumerate() {
            *m = smaller(q[k] - self.lo[k], self.hi[k] - q[k]);
        }
        let margin = smaller(smaller(margin[0], margin[1]), smaller(margin[2], margin[3]));
        margin >= 0.0 && margin * margin >= radius_sq
    }
}

/// An inner node's splitting plane: the left child holds coordinates `<= value` on `axis`, the
/// right child `>= value`.
#[derive(Debug, Clone, Copy)]
struct Split {
    /// 0, 1 or 2.
    axis: usize,
    value: f32,
}

/// [`LANES`] points in structure-of-arrays form; unused lanes are at +inf.
#[derive(Debug, Clone, Copy)]
struct Block {
    x: [f32; LANES],
    y: [f32; LANES],
    z: [f32; LANES],
}

impl Block {
    const PADDING: Self = Self {
        x: [f32::INFINITY; LANES],
        y: [f32::INFINITY; LANES],
        z: [f32::INFINITY; LANES],
    };
}

/// A complete, balanced k-d tree whose points are stored contiguously in tree order.
#[derive(Debug, Clone)]
pub(crate) struct KdTree {
    /// The model points, permuted so that every node covers one contiguous range.
    points: Vec<[f32; 3]>,
    /// Number of leaves, a power of two; leaf k is node `leaf_count + k`.
    leaf_count: usize,
    /// Bounding box of each node's points, indexed by node (index 0 unused).
    bounds: Vec<Aabb>,
    /// Each node's cell: the region its ancestors' splitting planes assign to it.
    cells: Vec<Aabb>,
    /// Splitting plane of each inner node (indices `1..leaf_count`).
    splits: Vec<Split>,
    /// Leaf k's points are blocks `k * blocks_per_leaf..(k + 1) * blocks_per_leaf`.
    blocks: Vec<Block>,
    blocks_per_leaf: usize,
}

/// The nearest point found for one query.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Nearest {
    /// The leaf holding the nearest point: a good start for a nearby query.
    pub(crate) leaf: usize,
    /// Squared distance in square metres.
    pub(crate) dist_sq: f32,
}

impl KdTree {
    /// Builds the tree; `points` must be non-empty and finite (checked by the caller).
    pub(crate) fn new(points: &[Point3<f32>]) -> Self {
        Self::with_max_leaf_points(points, MAX_LEAF_POINTS)
    }

    /// [`KdTree::new`] with another leaf size (`max_leaf_points >= 1`); tests use small leaves to
    /// get deep trees from few points.
    fn with_max_leaf_points(points: &[Point3<f32>], max_leaf_points: usize) -> Self {
        let leaf_count = points.len().div_ceil(max_leaf_points).next_power_of_two();
        // Recursive halving gives every leaf floor or ceil of n / leaf_count points.
        let blocks_per_leaf = points.len().div_ceil(leaf_count).div_ceil(LANES);
        let mut tree = Self {
            points: points.iter().map(|p| [p.x, p.y, p.z]).collect(),
            leaf_count,
            bounds: vec![Aabb::EMPTY; 2 * leaf_count],
            cells: vec![Aabb::EVERYTHING; 2 * leaf_count],
            splits: vec![
                Split {
                    axis: 0,
                    value: 0.0
                };
                leaf_count
            ],
            blocks: vec![Block::PADDING; leaf_count * blocks_per_leaf],
            blocks_per_leaf,
        };
        let mut points = std::mem::take(&mut tree.points);
        tree.build(1, &mut points, Aabb::EVERYTHING);
        tree.points = points;
        tree
    }

    /// The points in tree order; consecutive points are spatially close.
    pub(crate) fn points(&self) -> &[[f32; 3]] {
        &self.points
    }

    /// The leaf holding the first point of [`KdTree::points`].
    pub(crate) const FIRST_LEAF: usize = 0;

    /// The exact nearest-neighbour distance of `query`, starting at leaf `start`
    /// (`start < leaf count`, as every [`Nearest::leaf`] is).
    ///
    /// A start close to the answer lets the search stop after a few levels; any start gives the
    /// same distance.
    pub(crate) fn nearest(&self, query: [f32; 3], start: usize) -> Nearest {
        let query = [query[0], query[1], query[2], 0.0];
        let mut best = Nearest {
            leaf: start,
            dist_sq: self.leaf_dist_sq(start, query),
        };
        let mut node = self.leaf_count + start;
        // Points outside a node's cell are at least as far as its faces, so once the ball of the
        // best distance fits inside, nothing outside the node can be closer.
        while node > 1 && !self.cells[node].holds_ball(query, best.dist_sq) {
            self.search_subtree(node ^ 1, query, &mut best);
            node /= 2;
        }
        best
    }

    /// Improves `best` with the points below `root`, nearer child first, without a stack:
    /// climbing back from a finished node, the far child of the first ancestor reached from its
    /// near child is the next one to visit.
    fn search_subtree(&self, root: usize, query: Lanes, best: &mut Nearest) {
        let mut node = root;
        loop {
            if self.bounds[node].dist_sq(query) < best.dist_sq {
                if node < self.leaf_count {
                    node = self.near_child(node, query);
                    continue;
                }
                let leaf = node - self.leaf_count;
                let d = self.leaf_dist_sq(leaf, query);
                if d < best.dist_sq {
                    *best = Nearest { leaf, dist_sq: d };
                }
            }
            loop {
                if node == root {
                    return;
                }
                let parent = node / 2;
                if node == self.near_child(parent, query) {
                    node ^= 1;
                    break;
                }
                node = parent;
            }
        }
    }

    /// The child of inner node `node` on `query`'s side of the splitting plane.
    #[inline]
    fn near_child(&self, node: usize, query: Lanes) -> usize {
        let split = self.splits[node];
        // The mask keeps the index provably in bounds; the axis is below 3 anyway.
        2 * node + usize::from(query[split.axis & 3] > split.value)
    }

    /// The smallest squared distance from `query` to a point of leaf `leaf`.
    #[inline]
    fn leaf_dist_sq(&self, leaf: usize, query: Lanes) -> f32 {
        let start = leaf * self.blocks_per_leaf;
        let q = [query[0], query[1], query[2]];
        let mut lane_min = [f32::INFINITY; LANES];
        for block in &self.blocks[start..start + self.blocks_per_leaf] {
            for (lane, m) in lane_min.iter_mut().enumerate() {
                let d = dist_sq(q, [block.x[lane], block.y[lane], block.z[lane]]);
                *m = smaller(d, *m);
            }
        }
        lane_min.into_iter().fold(f32::INFINITY, smaller)
    }

    /// Fills node `node` and its subtree from `points`, whose cell is `cell`.
    fn build(&mut self, node: usize, points: &mut [[f32; 3]], cell: Aabb) {
        let bounds = Aabb::around(points);
        self.bounds[node] = bounds;
        self.cells[node] = cell;
        if node >= self.leaf_count {
            let start = (node - self.leaf_count) * self.blocks_per_leaf;
            for (block, chunk) in self.blocks[start..].iter_mut().zip(points.chunks(LANES)) {
                for (lane, p) in chunk.iter().enumerate() {
                    block.x[lane] = p[0];
                    block.y[lane] = p[1];
                    block.z[lane] = p[2];
                }
            }
            return;
        }
        // Split at the median of the widest axis, so that the tree stays balanced.
        let extent = [0, 1, 2].map(|k| bounds.hi[k] - bounds.lo[k]);
        let axis = if extent[0] >= extent[1] && extent[0] >= extent[2] {
            0
        } else if extent[1] >= extent[2] {
            1
        } else {
            2
        };
        let mid = points.len() / 2;
        // Nodes one level above the leaves hold at least floor(n / (leaf_count / 2)) >= max leaf
        // points >= 1 points (n > leaf_count / 2 * max leaf points), so `mid` indexes a point.
        // Leaves hold at least half the maximum, rounded down; an empty one has an empty box.
        points.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
        let value = points[mid][axis];
        self.splits[node] = Split { axis, value };
        let (left, right) = points.split_at_mut(mid);
        let mut left_cell = cell;
        left_cell.hi[axis] = value;
        let mut right_cell = cell;
        right_cell.lo[axis] = value;
        self.build(2 * node, left, left_cell);
        self.build(2 * node + 1, right, right_cell);
    }
}

/// Squared Euclidean distance, the one formula both the tree and brute force use.
pub(crate) fn dist_sq(a: [f32; 3], b: [f32; 3]) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(points: &[[f32; 3]], q: [f32; 3]) -> f32 {
        points
            .iter()
            .map(|&p| dist_sq(q, p))
            .fold(f32::INFINITY, f32::min)
    }

    /// Checks every start leaf: the distance equals brute force and the leaf holds such a point.
    fn assert_exact(tree: &KdTree, q: [f32; 3]) {
        let expected = brute(tree.points(), q);
        for start in 0..tree.leaf_count {
            let got = tree.nearest(q, start);
            assert_eq!(got.dist_sq, expected, "query {q:?}, start leaf {start}");
            assert_eq!(
                tree.leaf_dist_sq(got.leaf, [q[0], q[1], q[2], 0.0]),
                expected
            );
        }
    }

    #[test]
    fn matches_brute_force_on_a_grid_with_duplicates() {
        // A grid with every point twice exercises ties at split planes.
        let mut pts = Vec::new();
        for i in 0..7 {
            for j in 0..5 {
                for k in 0..3 {
                    let p = Point3::new(i as f32 * 0.01, j as f32 * 0.02, k as f32 * 0.03);
                    pts.push(p);
                    pts.push(p);
                }
            }
        }
        for max_leaf_points in [1, 4, 16, MAX_LEAF_POINTS] {
            let tree = KdTree::with_max_leaf_points(&pts, max_leaf_points);
            assert_eq!(tree.points().len(), pts.len());
            for a in 0..20 {
                let q = [
                    (a as f32 * 0.37).sin() * 0.08,
                    (a as f32 * 0.71).cos() * 0.1,
                    a as f32 * 0.005 - 0.02,
                ];
                assert_exact(&tree, q);
            }
            // Queries exactly on grid points and split planes.
            for p in pts.iter().step_by(7) {
                assert_exact(&tree, [p.x, p.y, p.z]);
            }
        }
    }

    #[test]
    fn matches_brute_force_on_a_sphere_with_queries_off_the_surface() {
        // A deeper tree (2,000 points) over a surface, queried inside and outside it.
        let pts: Vec<Point3<f32>> = (0..2000)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f32 + 0.5) / 2000.0;
                let r = (1.0 - z * z).sqrt();
                let a = i as f32 * 2.399_963;
                Point3::new(0.05 * r * a.cos(), 0.05 * r * a.sin(), 0.05 * z)
            })
            .collect();
        for max_leaf_points in [8, 32, MAX_LEAF_POINTS] {
            let tree = KdTree::with_max_leaf_points(&pts, max_leaf_points);
            assert!(tree.leaf_count >= 2000 / (2 * max_leaf_points));
            for (i, p) in pts.iter().enumerate().step_by(37) {
                let scale = 0.6 + 0.02 * (i % 40) as f32;
                assert_exact(&tree, [p.x * scale, p.y * scale + 0.003, p.z * scale]);
            }
        }
    }

    #[test]
    fn every_leaf_is_filled_evenly() {
        for (n, max_leaf_points) in [
            (1, 16),
            (2, 16),
            (16, 16),
            (17, 16),
            (100, 16),
            (2620, 16),
            (2621, MAX_LEAF_POINTS),
            (300, 2),
            (7, 3),
        ] {
            let pts: Vec<Point3<f32>> = (0..n)
                .map(|i| Point3::new(i as f32, (i * 7 % 13) as f32, 0.0))
                .collect();
            let tree = KdTree::with_max_leaf_points(&pts, max_leaf_points);
            let counts: Vec<usize> = (0..tree.leaf_count)
                .map(|leaf| {
                    let blocks =
                        &tree.blocks[leaf * tree.blocks_per_leaf..][..tree.blocks_per_leaf];
                    blocks
                        .iter()
                        .flat_map(|b| b.x)
                        .filter(|x| x.is_finite())
                        .count()
                })
                .collect();
            assert_eq!(counts.iter().sum::<usize>(), n);
            let (min, max) = (counts.iter().min(), counts.iter().max());
            assert!(*min.unwrap_or(&0) >= 1 && *max.unwrap_or(&0) <= max_leaf_points);
            assert!(
                max.unwrap_or(&0) - min.unwrap_or(&0) <= 1,
                "n = {n}: {counts:?}"
            );
        }
    }

    #[test]
    fn single_point_tree_is_one_leaf() {
        let tree = KdTree::new(&[Point3::new(1.0, 2.0, 3.0)]);
        let got = tree.nearest([1.0, 2.0, 4.0], KdTree::FIRST_LEAF);
        assert_eq!(got.leaf, 0);
        assert!((got.dist_sq - 1.0).abs() < 1e-6);
    }
}
