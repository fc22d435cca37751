//! Coordinate frames in the type system.
//!
//! Frames (Gade's notation, `DESIGN.md`):
//! - [`I`] inertial,
//! - [`E`] Earth-fixed WGS-84 ECEF (z to the North Pole, x to latitude 0 / longitude 0),
//! - [`L`] local level wander-azimuth frame (z down, no rotation relative to E about z),
//! - [`N`] north-east-down (input/output and display only),
//! - [`B`] body (forward-right-down).
//!
//! A [`Rot<A, X>`] is the rotation matrix `c_ax` in closest-frame order: `k_a = c_ax * k_x`.
//! A [`Vec3<F>`] is a vector decomposed in frame `F`. Multiplying a `Rot<A, X>` with a
//! `Vec3<Y>` where `Y != X`, or chaining `Rot<A, X> * Rot<Y, C>` with `X != Y`, does not compile.
//!
//! What the types do **not** catch: which point or motion a vector describes (`v_eb` versus
//! `v_ib` are both `Vec3<L>` once decomposed in L), and whether a matrix built with
//! [`Rot::from_matrix_unchecked`] really is orthonormal. The filter's large matrices stay in
//! plain `nalgebra` types; the frame tags are used where chains of rotations are built.

use core::fmt;
use core::marker::PhantomData;
use core::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

use nalgebra::{Matrix3, Vector3};

/// A coordinate frame tag.
pub trait Frame: Copy + Default + fmt::Debug + PartialEq + 'static {
    /// One-letter name used in Debug output.
    const NAME: &'static str;
}

macro_rules! frame {
    ($name:ident, $doc:literal) => {
        #[doc = $doc]
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
        pub struct $name;
        impl Frame for $name {
            const NAME: &'static str = stringify!($name);
        }
    };
}

frame!(I, "Inertial frame.");
frame!(
    E,
    "Earth-centred Earth-fixed WGS-84 frame: z to the North Pole, x to latitude 0, longitude 0."
);
frame!(
    L,
    "Local level wander-azimuth frame: z down along the ellipsoid normal, no rotation relative to E about z."
);
frame!(N, "Local north-east-down frame (input/output only).");
frame!(B, "Body frame: forward-right-down.");

/// A vector decomposed in frame `F`.
#[derive(Clone, Copy, PartialEq)]
pub struct Vec3<F: Frame> {
    v: Vector3<f64>,
    _f: PhantomData<F>,
}

impl<F: Frame> fmt::Debug for Vec3<F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "Vec3<{}>[{}, {}, {}]",
            F::NAME,
            self.v.x,
            self.v.y,
            self.v.z
        )
    }
}

impl<F: Frame> Default for Vec3<F> {
    fn default() -> Self {
        Self::zeros()
    }
}

impl<F: Frame> Vec3<F> {
    /// Tag a plain vector as decomposed in `F`.
    #[inline]
    pub const fn from_vector(v: Vector3<f64>) -> Self {
        Self { v, _f: PhantomData }
    }
    /// Vector from components in `F`.
    #[inline]
    pub fn new(x: f64, y: f64, z: f64) -> Self {
        Self::from_vector(Vector3::new(x, y, z))
    }
    /// The zero vector.
    #[inline]
    pub fn zeros() -> Self {
        Self::from_vector(Vector3::zeros())
    }
    /// The untagged components.
    #[inline]
    pub fn vector(&self) -> &Vector3<f64> {
        &self.v
    }
    /// The untagged components, by value.
    #[inline]
    pub fn into_vector(self) -> Vector3<f64> {
        self.v
    }
    /// Cross product of two vectors decomposed in the same frame.
    #[inline]
    pub fn cross(&self, other: &Self) -> Self {
        Self::from_vector(self.v.cross(&other.v))
    }
    /// Dot product of two vectors decomposed in the same frame.
    #[inline]
    pub fn dot(&self, other: &Self) -> f64 {
        self.v.dot(&other.v)
    }
    /// Euclidean norm.
    #[inline]
    pub fn norm(&self) -> f64 {
        self.v.norm()
    }
    /// Component `i` (0, 1, 2).
    #[inline]
    pub fn get(&self, i: usize) -> f64 {
        self.v[i]
    }
    /// Whether every component is finite.
    #[inline]
    pub fn is_finite(&self) -> bool {
        self.v.iter().all(|x| x.is_finite())
    }
}

impl<F: Frame> Add for Vec3<F> {
    type Output = Self;
    #[inline]
    fn add(self, rhs: Self) -> Self {
        Self::from_vector(self.v + rhs.v)
    }
}
impl<F: Frame> AddAssign for Vec3<F> {
    #[inline]
    fn add_assign(&mut self, rhs: Self) {
        self.v += rhs.v;
    }
}
impl<F: Frame> Sub for Vec3<F> {
    type Output = Self;
    #[inline]
    fn sub(self, rhs: Self) -> Self {
        Self::from_vector(self.v - rhs.v)
    }
}
impl<F: Frame> SubAssign for Vec3<F> {
    #[inline]
    fn sub_assign(&mut self, rhs: Self) {
        self.v -= rhs.v;
    }
}
impl<F: Frame> Neg for Vec3<F> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self::from_vector(-self.v)
    }
}
impl<F: Frame> Mul<f64> for Vec3<F> {
    type Output = Self;
    #[inline]
    fn mul(self, rhs: f64) -> Self {
        Self::from_vector(self.v * rhs)
    }
}
impl<F: Frame> Mul<Vec3<F>> for f64 {
    type Output = Vec3<F>;
    #[inline]
    fn mul(self, rhs: Vec3<F>) -> Vec3<F> {
        Vec3::from_vector(rhs.v * self)
    }
}

/// The rotation matrix `c_ax` between frames `A` and `X`: `k_a = c_ax * k_x`.
#[derive(Clone, Copy, PartialEq)]
pub struct Rot<A: Frame, X: Frame> {
    m: Matrix3<f64>,
    _f: PhantomData<(A, X)>,
}

impl<A: Frame, X: Frame> fmt::Debug for Rot<A, X> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Rot<{}, {}>{:?}", A::NAME, X::NAME, self.m)
    }
}

impl<A: Frame, X: Frame> Rot<A, X> {
    /// Tag a matrix as `c_ax`. The caller guarantees that it is orthonormal with determinant +1
    /// (checked with `debug_assert!` only).
    #[inline]
    pub fn from_matrix_unchecked(m: Matrix3<f64>) -> Self {
        debug_assert!(
            crate::rotation::orthonormality_error(&m) < 1e-6,
            "not a rotation matrix: {m}"
        );
        Self { m, _f: PhantomData }
    }
    /// The identity rotation (frames `A` and `X` coincide).
    #[inline]
    pub fn identity() -> Self {
        Self {
            m: Matrix3::identity(),
            _f: PhantomData,
        }
    }
    /// The untagged matrix.
    #[inline]
    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.m
    }
    /// The inverse rotation `c_xa = c_ax^T`.
    #[inline]
    pub fn transpose(&self) -> Rot<X, A> {
        Rot {
            m: self.m.transpose(),
            _f: PhantomData,
        }
    }
    /// Re-orthonormalised copy (numeric drift control), see [`crate::rotation::orthonormalize`].
    #[inline]
    pub fn orthonormalized(&self) -> Self {
        Self {
            m: crate::rotation::orthonormalize(&self.m),
            _f: PhantomData,
        }
    }
    /// `c_ax exp([phi x])`: frame X turned by the small rotation `phi` about its own axes
    /// (the result is a rotation whenever `self` is one; `phi` in X components) [rad].
    #[inline]
    pub fn turned_second(&self, phi_x: &Vec3<X>) -> Self {
        Self {
            m: self.m * crate::rotation::exp_so3(phi_x.vector()),
            _f: PhantomData,
        }
    }
    /// `exp([phi x]) c_ax`: frame A turned by the rotation `phi` about its own axes, seen from
    /// A (`phi` in A components) [rad].
    #[inline]
    pub fn turned_first(&self, phi_a: &Vec3<A>) -> Self {
        Self {
            m: crate::rotation::exp_so3(phi_a.vector()) * self.m,
            _f: PhantomData,
        }
    }
    /// Tag a matrix read from outside (a file, a message) as `c_ax` after checking that it is
    /// finite, orthonormal to `tol` and of determinant +1.
    pub fn try_from_matrix(m: Matrix3<f64>, tol: f64) -> Option<Self> {
        (m.iter().all(|x| x.is_finite())
            && crate::rotation::orthonormality_error(&m) <= tol
            && m.determinant() > 0.0)
            .then_some(Self { m, _f: PhantomData })
    }
    /// Rotation angle between this and another `c_ax` [rad]: the norm of
    /// `log(c_ax_other^T * c_ax)`.
    pub fn angle_to(&self, other: &Self) -> f64 {
        crate::rotation::log_so3(&(other.m.transpose() * self.m)).norm()
    }
}

impl<A: Frame, X: Frame> Mul<Vec3<X>> for Rot<A, X> {
    type Output = Vec3<A>;
    #[inline]
    fn mul(self, rhs: Vec3<X>) -> Vec3<A> {
        Vec3::from_vector(self.m * rhs.v)
    }
}
impl<A: Frame, X: Frame> Mul<Vec3<X>> for &Rot<A, X> {
    type Output = Vec3<A>;
    #[inline]
    fn mul(self, rhs: Vec3<X>) -> Vec3<A> {
        Vec3::from_vector(self.m * rhs.v)
    }
}
impl<A: Frame, X: Frame, C: Frame> Mul<Rot<X, C>> for Rot<A, X> {
    type Output = Rot<A, C>;
    #[inline]
    fn mul(self, rhs: Rot<X, C>) -> Rot<A, C> {
        Rot {
            m: self.m * rhs.m,
            _f: PhantomData,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chain_and_transpose_follow_closest_frame_order() {
        let c_el: Rot<E, L> =
            Rot::from_matrix_unchecked(crate::rotation::exp_so3(&Vector3::new(0.1, 0.2, 0.3)));
        let c_lb: Rot<L, B> =
            Rot::from_matrix_unchecked(crate::rotation::exp_so3(&Vector3::new(-0.3, 0.5, 1.0)));
        let f_b = Vec3::<B>::new(1.0, 2.0, 3.0);
        let via_l: Vec3<E> = c_el * (c_lb * f_b);
        let direct: Vec3<E> = (c_el * c_lb) * f_b;
        assert!((via_l - direct).norm() < 1e-15);
        let back: Vec3<B> = (c_el * c_lb).transpose() * direct;
        assert!((back - f_b).norm() < 1e-14);
    }
}
