//! Arithmetic over a small fixed batch of nodes ("lanes"), so that one generic collision serves
//! the scalar slow paths (`f64`) and the kernel (`Lanes`, eight nodes at once). Every operation
//! on `Lanes` is a plain loop over eight values, which LLVM turns into one vector instruction;
//! the loop vectoriser alone does not vectorise a 19-population collision.

use std::ops::{Add, Mul, Neg, Sub};

/// Number of nodes processed together by the kernel.
pub const LANES: usize = 8;

/// What the collision needs of a number type.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Mul<f64, Output = Self>
    + Neg<Output = Self>
{
    fn splat(v: f64) -> Self;
    fn sqrt(self) -> Self;
    fn recip(self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn recip(self) -> Self {
        1.0 / self
    }
}

/// Eight f64 values.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(align(64))]
pub struct Lanes(pub [f64; LANES]);

macro_rules! lanewise {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $f(self, o: Lanes) -> Lanes {
                let mut v = [0.0; LANES];
                for l in 0..LANES {
                    v[l] = self.0[l] $op o.0[l];
                }
                Lanes(v)
            }
        }
    };
}
lanewise!(Add, add, +);
lanewise!(Sub, sub, -);
lanewise!(Mul, mul, *);

impl Mul<f64> for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn mul(self, o: f64) -> Lanes {
        Lanes(self.0.map(|v| v * o))
    }
}

impl Neg for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn neg(self) -> Lanes {
        Lanes(self.0.map(|v| -v))
    }
}

impl Real for Lanes {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Lanes([v; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Lanes(self.0.map(f64::sqrt))
    }
    #[inline(always)]
    fn recip(self) -> Self {
        Lanes(self.0.map(|v| 1.0 / v))
    }
}

impl Lanes {
    /// Load eight consecutive values starting at `at`.
    #[inline(always)]
    pub fn load(s: &[f64], at: usize) -> Lanes {
        let mut v = [0.0; LANES];
        v.copy_from_slice(&s[at..at + LANES]);
        Lanes(v)
    }
    /// Store eight consecutive values starting at `at`.
    #[inline(always)]
    pub fn store(self, s: &mut [f64], at: usize) {
        s[at..at + LANES].copy_from_slice(&self.0);
    }
}
