//! No-slip walls by halfway bounce-back (Ladd 1994; DL09 §6; docs/physics.md §6).
//!
//! A population that would stream from a solid node (or across a wall face) into fluid node x
//! in direction i is instead the population that left x towards the wall, reflected:
//! n_i(x, t+1) = n*_opp(i)(x, t) + 2 w_i ρ (c_i·u_w)/c_s² for a wall moving with u_w.
//! The wall lies halfway between the fluid node and the solid one, so face walls sit exactly
//! on the box faces (nodes at (i+½)a).

use crate::error::{Error, Result};
use crate::lattice::d3q19::{C, CS2, Q, W};
use crate::lattice::subdomain::Subdomain;

/// A box face.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Face {
    XLo = 0,
    XHi = 1,
    YLo = 2,
    YHi = 3,
    ZLo = 4,
    ZHi = 5,
}

impl Face {
    pub const ALL: [Face; 6] = [
        Face::XLo,
        Face::XHi,
        Face::YLo,
        Face::YHi,
        Face::ZLo,
        Face::ZHi,
    ];

    /// Parse "xlo", "xhi", "ylo", "yhi", "zlo" or "zhi".
    pub fn parse(name: &str) -> Result<Face> {
        Face::ALL
            .into_iter()
            .find(|f| f.name() == name)
            .ok_or_else(|| {
                Error::param(
                    "face",
                    name,
                    "one of \"xlo\", \"xhi\", \"ylo\", \"yhi\", \"zlo\", \"zhi\"",
                )
            })
    }

    pub fn name(self) -> &'static str {
        ["xlo", "xhi", "ylo", "yhi", "zlo", "zhi"][self as usize]
    }

    /// Axis normal to the face.
    pub fn axis(self) -> usize {
        self as usize / 2
    }
}

/// One bounced link: node `x` of its row receives direction `i` from its own opposite
/// population plus `delta` (the moving-wall term).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Link {
    pub x: u32,
    pub i: u8,
    pub delta: f64,
}

/// Where the pre-collision population n_i(x) comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Source {
    /// Streamed from this local node, which lies one node outside the block (a ghost) where
    /// the source is another subdomain's.
    Node([isize; 3]),
    /// Bounced back at a wall: the node's own opposite population plus `delta`.
    Bounce(f64),
}

/// The solid geometry of a fluid block: face walls and a solid-node mask.
#[derive(Clone, Debug, Default)]
pub struct Walls {
    /// Velocity (lattice units) of each face that is a wall.
    pub faces: [Option<[f64; 3]>; 6],
    /// Solid flag per local node (empty = no solid nodes).
    pub solid: Vec<bool>,
    /// Solid flags of the block and its ghost layer, (nx + 2h_x)(ny + 2h_y)(nz + 2h_z) nodes x
    /// fastest, where the lattice is split (empty otherwise, or with no solid nodes anywhere).
    pub ghost_solid: Vec<bool>,
}

impl Walls {
    /// An axis with a wall on either face is not periodic; its other face is a wall at rest
    /// unless given its own velocity.
    pub fn walled(&self, axis: usize) -> bool {
        self.faces[2 * axis].is_some() || self.faces[2 * axis + 1].is_some()
    }

    fn face_velocity(&self, axis: usize, hi: bool) -> [f64; 3] {
        self.faces[2 * axis + hi as usize].unwrap_or([0.0; 3])
    }

    pub fn is_solid(&self, node: usize) -> bool {
        !self.solid.is_empty() && self.solid[node]
    }

    /// Whether local node `p` of `sub` (one outside the block on split axes: a ghost) is solid.
    #[inline]
    pub fn is_solid_at(&self, sub: &Subdomain, p: [isize; 3]) -> bool {
        let n = sub.block.shape;
        if !sub.is_split() {
            return self.is_solid(sub.block.node(p[0] as usize, p[1] as usize, p[2] as usize));
        }
        if self.ghost_solid.is_empty() {
            return false;
        }
        let h: [isize; 3] = std::array::from_fn(|a| isize::from(sub.split(a)));
        let e: [isize; 3] = std::array::from_fn(|a| n[a] as isize + 2 * h[a]);
        self.ghost_solid[((p[0] + h[0]) + e[0] * ((p[1] + h[1]) + e[1] * (p[2] + h[2]))) as usize]
    }

    /// Source of n_i at local node (x, y, z) of `sub`, for a wall density `rho`. Walls lie on
    /// the faces of the global box.
    pub fn source(&self, sub: &Subdomain, xyz: [usize; 3], i: usize, rho: f64) -> Source {
        let b = &sub.block;
        let mut s = [0isize; 3];
        for a in 0..3 {
            let c = C[i][a];
            let p = xyz[a] as i64 - c as i64;
            let g = b.offset[a] as i64 + p;
            if c != 0 && self.walled(a) && (g < 0 || g >= b.global[a] as i64) {
                // Crossing face `hi` when the source lies beyond the upper face.
                let uw = self.face_velocity(a, g >= b.global[a] as i64);
                return Source::Bounce(moving_wall_delta(i, uw, rho));
            }
            s[a] = if sub.split(a) {
                p as isize
            } else {
                p.rem_euclid(b.shape[a] as i64) as isize
            };
        }
        if self.is_solid_at(sub, s) {
            Source::Bounce(0.0)
        } else {
            Source::Node(s)
        }
    }

    /// Bounced links of every fluid row, and the solid nodes of every row, in CSR form.
    pub fn build_links(&self, sub: &Subdomain, rho: f64) -> LinkTable {
        let block = &sub.block;
        let [nx, ny, nz] = block.shape;
        let mut t = LinkTable {
            links: Vec::new(),
            link_start: Vec::with_capacity(block.rows() + 1),
            solid_x: Vec::new(),
            solid_start: Vec::with_capacity(block.rows() + 1),
        };
        for z in 0..nz {
            for y in 0..ny {
                t.link_start.push(t.links.len() as u32);
                t.solid_start.push(t.solid_x.len() as u32);
                for x in 0..nx {
                    if self.is_solid(block.node(x, y, z)) {
                        t.solid_x.push(x as u32);
                        continue;
                    }
                    for i in 1..Q {
                        if let Source::Bounce(delta) = self.source(sub, [x, y, z], i, rho) {
                            t.links.push(Link {
                                x: x as u32,
                                i: i as u8,
                                delta,
                            });
                        }
                    }
                }
            }
        }
        t.link_start.push(t.links.len() as u32);
        t.solid_start.push(t.solid_x.len() as u32);
        t
    }
}

/// 2 w_i ρ (c_i·u_w)/c_s² for the population arriving in direction i from a wall moving at u_w.
pub fn moving_wall_delta(i: usize, uw: [f64; 3], rho: f64) -> f64 {
    let cu: f64 = (0..3).map(|a| C[i][a] as f64 * uw[a]).sum();
    2.0 * W[i] * rho * cu / CS2
}

/// Per-row bounced links and solid nodes (compressed rows: entries of row r are
/// `start[r]..start[r+1]`).
#[derive(Clone, Debug, Default)]
pub struct LinkTable {
    pub links: Vec<Link>,
    pub link_start: Vec<u32>,
    pub solid_x: Vec<u32>,
    pub solid_start: Vec<u32>,
}

impl LinkTable {
    pub fn row_links(&self, row: usize) -> &[Link] {
        &self.links[self.link_start[row] as usize..self.link_start[row + 1] as usize]
    }
    pub fn row_solids(&self, row: usize) -> &[u32] {
        &self.solid_x[self.solid_start[row] as usize..self.solid_start[row + 1] as usize]
    }
}
