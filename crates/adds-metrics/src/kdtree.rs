//! A static k-d tree over one model's points, answering nearest-neighbour distances for ADD-S.

use nalgebra::Point3;

/// Leaves hold at most this many points; scanning a few contiguous points beats descending further.
const LEAF_SIZE: usize = 16;

/// Pending siblings: at most one per level of the current path, and a balanced tree over
/// u32-indexed points has at most 33 levels.
const STACK_DEPTH: usize = 64;

/// A balanced k-d tree whose points are stored contiguously in tree order.
#[derive(Debug, Clone)]
pub(crate) struct KdTree {
    /// The model points, permuted so that every node covers one contiguous range.
    points: Vec<[f32; 3]>,
    /// Nodes in pre-order: an inner node's left child directly follows it.
    nodes: Vec<Node>,
}

/// One node: the bounding box of its points and, for inner nodes, where the right child is.
#[derive(Debug, Clone, Copy)]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    /// The node's points are `start..end` of the tree-ordered array.
    start: u32,
    end: u32,
    /// Index of the right child; 0 marks a leaf (the root is never a child).
    right: u32,
}

impl Node {
    /// Squared distance from `q` to the box (0 inside): a lower bound for every point in it.
    fn box_dist_sq(&self, q: [f32; 3]) -> f32 {
        let mut d = 0.0;
        for ((lo, hi), q) in self.lo.iter().zip(&self.hi).zip(&q) {
            let gap = (lo - q).max(q - hi).max(0.0);
            d += gap * gap;
        }
        d
    }
}

/// The nearest point found for one query.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Nearest {
    /// Index into [`KdTree::points`].
    pub(crate) index: usize,
    /// Squared distance in square metres.
    pub(crate) dist_sq: f32,
}

impl KdTree {
    /// Builds the tree; `points` must be non-empty and finite (checked by the caller).
    pub(crate) fn new(points: &[Point3<f32>]) -> Self {
        let mut tree_points: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF_SIZE + 1);
        build(&mut tree_points, 0, &mut nodes);
        Self {
            points: tree_points,
            nodes,
        }
    }

    /// The points in tree order; consecutive points are spatially close.
    pub(crate) fn points(&self) -> &[[f32; 3]] {
        &self.points
    }

    /// The exact nearest neighbour of `query`, starting from the upper bound given by point `seed`.
    ///
    /// A good seed (a point known to be close) prunes most of the tree; any seed gives the same distance.
    pub(crate) fn nearest(&self, query: [f32; 3], seed: usize) -> Nearest {
        let mut best = Nearest {
            index: seed,
            dist_sq: dist_sq(query, self.points[seed]),
        };
        // Pending far children with the lower bound they had when pushed.
        let mut pending = [(0u32, 0.0f32); STACK_DEPTH];
        let mut top = 0;
        let mut node = 0;
        loop {
            let n = &self.nodes[node];
            if n.right == 0 {
                for index in n.start as usize..n.end as usize {
                    let d = dist_sq(query, self.points[index]);
                    // Selects rather than branches: which point wins is unpredictable.
                    let better = d < best.dist_sq;
                    best.index = if better { index } else { best.index };
                    best.dist_sq = if better { d } else { best.dist_sq };
                }
            } else {
                let (left, right) = (node + 1, n.right as usize);
                let d_left = self.nodes[left].box_dist_sq(query);
                let d_right = self.nodes[right].box_dist_sq(query);
                let (near, d_near, far, d_far) = if d_left <= d_right {
                    (left, d_left, right, d_right)
                } else {
                    (right, d_right, left, d_left)
                };
                // A balanced tree over u32-indexed points is at most 33 levels deep, so the
                // stack (one entry per level) cannot overflow.
                if d_far < best.dist_sq {
                    pending[top] = (far as u32, d_far);
                    top += 1;
                }
                if d_near < best.dist_sq {
                    node = near;
                    continue;
                }
            }
            loop {
                if top == 0 {
                    return best;
                }
                top -= 1;
                let (candidate, bound) = pending[top];
                // The best distance may have shrunk since the node was pushed.
                if bound < best.dist_sq {
                    node = candidate as usize;
                    break;
                }
            }
        }
    }
}

/// Squared Euclidean distance, the one formula both the tree and brute force use.
pub(crate) fn dist_sq(a: [f32; 3], b: [f32; 3]) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// Builds the subtree over `points` (which start at `offset` in the whole array) in pre-order.
fn build(points: &mut [[f32; 3]], offset: usize, nodes: &mut Vec<Node>) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let this = nodes.len();
    // Model sizes are far below u32::MAX points (YCB-Video models have 2,621).
    nodes.push(Node {
        lo,
        hi,
        start: offset as u32,
        end: (offset + points.len()) as u32,
        right: 0,
    });
    if points.len() <= LEAF_SIZE {
        return;
    }
    // Split at the median of the widest axis, so that the tree stays balanced.
    let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let axis = if extent[0] >= extent[1] && extent[0] >= extent[2] {
        0
    } else if extent[1] >= extent[2] {
        1
    } else {
        2
    };
    let mid = points.len() / 2;
    points.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
    let (left, right) = points.split_at_mut(mid);
    build(left, offset, nodes);
    nodes[this].right = nodes.len() as u32;
    build(right, offset + mid, nodes);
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
        let tree = KdTree::new(&pts);
        assert_eq!(tree.points().len(), pts.len());
        for a in 0..20 {
            let q = [
                (a as f32 * 0.37).sin() * 0.08,
                (a as f32 * 0.71).cos() * 0.1,
                a as f32 * 0.005 - 0.02,
            ];
            for seed in [0, pts.len() - 1] {
                let got = tree.nearest(q, seed);
                assert_eq!(got.dist_sq, brute(tree.points(), q));
                assert_eq!(got.dist_sq, dist_sq(q, tree.points()[got.index]));
            }
        }
    }

    #[test]
    fn single_point_tree_is_one_leaf() {
        let tree = KdTree::new(&[Point3::new(1.0, 2.0, 3.0)]);
        let got = tree.nearest([1.0, 2.0, 4.0], 0);
        assert_eq!(got.index, 0);
        assert!((got.dist_sq - 1.0).abs() < 1e-6);
    }
}
