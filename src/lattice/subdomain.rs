//! The split of the global lattice into subdomains: a grid of `parts[0] × parts[1] × parts[2]`
//! blocks cut at planes, each owned by one rank of a [`crate::comm::Transport`] (rank
//! order x fastest). Neighbours across a face are those of the periodic grid of blocks; an
//! axis cut into one part is wholly owned, and its periodic wrap stays inside the block.

use super::Block;
use crate::error::{Error, Result};

/// The cuts of the global lattice along each axis.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Decomposition {
    global: [usize; 3],
    /// Per axis, the first node of each part and the end: `cuts[a][p]..cuts[a][p + 1]`.
    cuts: [Vec<usize>; 3],
}

/// One block of a [`Decomposition`]: where it lies, and who its neighbours are.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Subdomain {
    /// Place and shape in the global lattice.
    pub block: Block,
    /// Position in the grid of parts.
    pub coords: [usize; 3],
    /// Parts per axis.
    pub parts: [usize; 3],
    /// Rank of this block.
    pub rank: usize,
    /// Ranks of the neighbours across the low and high face of each axis (periodic grid).
    pub neighbours: [[usize; 2]; 3],
    /// The cuts of the whole decomposition (see [`Decomposition::from_cuts`]).
    pub cuts: [Vec<usize>; 3],
}

impl Decomposition {
    /// `parts[a]` parts along axis a of as equal length as possible, the longer ones first
    /// (30 nodes over 4 parts: 8, 8, 7, 7).
    pub fn even(global: [usize; 3], parts: [usize; 3]) -> Result<Self> {
        let cuts = std::array::from_fn(|a| {
            let (n, p) = (global[a], parts[a].max(1));
            let mut c = Vec::with_capacity(p + 1);
            c.push(0);
            for k in 0..p {
                c.push(c[k] + n / p + usize::from(k < n % p));
            }
            c
        });
        Self::from_cuts(global, cuts, parts)
    }

    /// The parts given by their cut positions: per axis, increasing node indices from 0 to the
    /// global length (e.g. from a host's sub-boxes).
    pub fn from_cuts(global: [usize; 3], cuts: [Vec<usize>; 3], parts: [usize; 3]) -> Result<Self> {
        Block::whole(global)?;
        for a in 0..3 {
            let axis = ["x", "y", "z"][a];
            let c = &cuts[a];
            if parts[a] == 0 || parts[a] > global[a] {
                return Err(Error::param(
                    format!("parts along {axis}"),
                    parts[a],
                    format!("must be between 1 and the {} nodes along {axis}", global[a]),
                ));
            }
            let ok = c.len() == parts[a] + 1
                && c[0] == 0
                && c[parts[a]] == global[a]
                && c.windows(2).all(|w| w[1] > w[0]);
            if !ok {
                return Err(Error::param(
                    format!("cuts along {axis}"),
                    format!("{c:?}"),
                    format!(
                        "must rise strictly from 0 to {} in {} parts (every part at least one \
                         node)",
                        global[a], parts[a]
                    ),
                ));
            }
        }
        Ok(Decomposition { global, cuts })
    }

    /// The parts per axis for `ranks` subdomains of `global` that exchange the fewest ghost
    /// nodes: of the products px·py·pz = ranks (each at most the nodes along its axis), the
    /// least summed cut area Σ_{a split} p_a · (nodes / n_a) (the ghost nodes exchanged per
    /// step); among equals the fewest split axes (fewer messages), then the most parts along
    /// z, then y (their layers are contiguous in memory). None if no product fits.
    pub fn dims(global: [usize; 3], ranks: usize) -> Option<[usize; 3]> {
        let nodes: usize = global.iter().product();
        let mut best: Option<(usize, [usize; 3])> = None;
        for px in (1..=ranks).filter(|&p| ranks.is_multiple_of(p)) {
            for py in (1..=ranks / px).filter(|&p| (ranks / px).is_multiple_of(p)) {
                let p = [px, py, ranks / px / py];
                if (0..3).any(|a| p[a] > global[a]) {
                    continue;
                }
                let area: usize = (0..3)
                    .filter(|&a| p[a] > 1)
                    .map(|a| p[a] * (nodes / global[a]))
                    .sum();
                let split = |q: [usize; 3]| q.iter().filter(|&&k| k > 1).count();
                let better = match best {
                    None => true,
                    Some((b, q)) => {
                        (area, split(p)) < (b, split(q))
                            || ((area, split(p)) == (b, split(q)) && [p[2], p[1]] > [q[2], q[1]])
                    }
                };
                if better {
                    best = Some((area, p));
                }
            }
        }
        best.map(|b| b.1)
    }

    /// Parts per axis.
    pub fn parts(&self) -> [usize; 3] {
        std::array::from_fn(|a| self.cuts[a].len() - 1)
    }

    /// Number of subdomains.
    pub fn len(&self) -> usize {
        self.parts().iter().product()
    }

    /// Never true: a decomposition has at least one part.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The subdomain of `rank` (x fastest over the grid of parts).
    pub fn subdomain(&self, rank: usize) -> Result<Subdomain> {
        let parts = self.parts();
        if rank >= self.len() {
            return Err(Error::param(
                "rank",
                rank,
                format!("must be below the {} subdomains", self.len()),
            ));
        }
        let coords = [
            rank % parts[0],
            (rank / parts[0]) % parts[1],
            rank / (parts[0] * parts[1]),
        ];
        let rank_of = |c: [usize; 3]| c[0] + parts[0] * (c[1] + parts[1] * c[2]);
        let neighbours = std::array::from_fn(|a| {
            let mut lo = coords;
            lo[a] = (coords[a] + parts[a] - 1) % parts[a];
            let mut hi = coords;
            hi[a] = (coords[a] + 1) % parts[a];
            [rank_of(lo), rank_of(hi)]
        });
        Ok(Subdomain {
            block: Block {
                global: self.global,
                offset: std::array::from_fn(|a| self.cuts[a][coords[a]]),
                shape: std::array::from_fn(|a| {
                    self.cuts[a][coords[a] + 1] - self.cuts[a][coords[a]]
                }),
            },
            coords,
            parts,
            rank,
            neighbours,
            cuts: self.cuts.clone(),
        })
    }
}

impl Subdomain {
    /// The one subdomain of an undivided lattice.
    pub fn whole(shape: [usize; 3]) -> Result<Self> {
        Decomposition::even(shape, [1; 3])?.subdomain(0)
    }

    /// Whether the lattice is cut along `axis` (else this block owns the whole periodic axis).
    pub fn split(&self, axis: usize) -> bool {
        self.parts[axis] > 1
    }

    /// The rank that owns global node `g`.
    pub fn rank_of(&self, g: [usize; 3]) -> usize {
        let part = |a: usize| self.cuts[a].partition_point(|&c| c <= g[a]) - 1;
        part(0) + self.parts[0] * (part(1) + self.parts[1] * part(2))
    }

    /// Whether any axis is cut.
    pub fn is_split(&self) -> bool {
        (0..3).any(|a| self.split(a))
    }

    /// Whether this block touches the global face `hi` (false: low face) of `axis`.
    pub fn touches(&self, axis: usize, hi: bool) -> bool {
        if hi {
            self.block.offset[axis] + self.block.shape[axis] == self.block.global[axis]
        } else {
            self.block.offset[axis] == 0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uneven_parts_tile_the_lattice() {
        let d = Decomposition::even([30, 5, 7], [4, 1, 2]).unwrap();
        assert_eq!(d.len(), 8);
        let lens: Vec<usize> = (0..4)
            .map(|r| d.subdomain(r).unwrap().block.shape[0])
            .collect();
        assert_eq!(lens, [8, 8, 7, 7]);
        let s = d.subdomain(7).unwrap();
        assert_eq!(s.coords, [3, 0, 1]);
        assert_eq!(s.block.offset, [23, 0, 4]);
        assert_eq!(s.neighbours, [[6, 4], [7, 7], [3, 3]]);
        assert!(s.touches(0, true) && !s.touches(0, false) && s.touches(2, true));
        assert_eq!(s.rank_of([23, 4, 4]), 7);
        assert_eq!(s.rank_of([22, 0, 3]), 2);
        let mut covered = vec![0; 30 * 5 * 7];
        for r in 0..d.len() {
            let b = d.subdomain(r).unwrap().block;
            for z in 0..b.shape[2] {
                for y in 0..b.shape[1] {
                    for x in 0..b.shape[0] {
                        covered[b.global_index(x, y, z) as usize] += 1;
                    }
                }
            }
        }
        assert!(covered.iter().all(|&c| c == 1));
    }

    #[test]
    fn dims_cut_the_least_area() {
        assert_eq!(Decomposition::dims([64; 3], 1), Some([1, 1, 1]));
        assert_eq!(Decomposition::dims([64; 3], 2), Some([1, 1, 2]));
        // Slabs and pencils cut as much at 4 and 8 ranks; slabs need fewer messages.
        assert_eq!(Decomposition::dims([64; 3], 4), Some([1, 1, 4]));
        assert_eq!(Decomposition::dims([64; 3], 8), Some([1, 2, 4]));
        assert_eq!(Decomposition::dims([64; 3], 64), Some([4, 4, 4]));
        assert_eq!(Decomposition::dims([64, 16, 16], 4), Some([4, 1, 1]));
        assert_eq!(Decomposition::dims([12, 10, 9], 3), Some([3, 1, 1]));
        assert_eq!(Decomposition::dims([4, 4, 4], 7), None);
    }

    #[test]
    fn bad_cuts_are_refused() {
        let e = Decomposition::even([3, 4, 4], [4, 1, 1])
            .unwrap_err()
            .to_string();
        assert!(e.contains("parts along x = 4"), "{e}");
        let e = Decomposition::from_cuts(
            [8, 4, 4],
            [vec![0, 4, 4, 8], vec![0, 4], vec![0, 4]],
            [3, 1, 1],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("cuts along x = [0, 4, 4, 8]"), "{e}");
    }
}
