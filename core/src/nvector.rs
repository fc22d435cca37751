//! Nonsingular horizontal position: the n-vector (Gade (2010), "A Nonsingular Horizontal
//! Position Representation", J. Navigation 63(3)), in the usual ECEF axes (z to the North
//! Pole), plus height above the WGS-84 ellipsoid.
//!
//! Latitude and longitude appear only in [`Position::from_lat_lon`] and
//! [`Position::lat_lon`] (input and output).

use nalgebra::{Matrix3, Vector3};

use crate::earth::{Ellipsoid, MAX_HEIGHT, MIN_HEIGHT};
use crate::frames::{E, L, N, Rot, Vec3};
use crate::rotation::rot_z;

/// Why a position could not be formed.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum PositionError {
    /// An input component is NaN or infinite.
    #[error("position input is not finite")]
    NotFinite,
    /// The n-vector has (near) zero length.
    #[error("n-vector has zero length")]
    ZeroNVector,
    /// A latitude beyond +-90 deg.
    #[error("latitude {lat_deg} deg is beyond +-90 deg")]
    LatitudeOutOfRange {
        /// The latitude [deg].
        lat_deg: f64,
    },
    /// The height is outside the supported range.
    #[error("height {height_m} m is outside the supported range [{MIN_HEIGHT} m, {MAX_HEIGHT} m]")]
    HeightOutOfRange {
        /// The offending height [m].
        height_m: f64,
    },
    /// The ECEF point lies too close to the Earth's centre for a unique ellipsoidal height
    /// (inside the ellipsoid's evolute), far below the supported height range.
    #[error("ECEF point is too close to the Earth's centre")]
    NearEarthCentre,
}

/// Position of a point B relative to E: n-vector (unit normal to the ellipsoid, decomposed
/// in E) and height above the ellipsoid [m].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Position {
    /// n-vector `n_eb_e`, unit length.
    pub n_eb_e: Vec3<E>,
    /// Height above the WGS-84 ellipsoid [m].
    pub h: f64,
}

/// n-vector from geodetic latitude and longitude [rad] (Gade (2010) Table 2, z-polar axes).
#[inline]
pub fn n_from_lat_lon(lat: f64, lon: f64) -> Vec3<E> {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    Vec3::new(cl * co, cl * so, sl)
}

/// Geodetic latitude and longitude [rad] of an n-vector. Longitude is in (-pi, pi]; at the
/// poles it is 0 by convention (atan2(0, 0)).
#[inline]
pub fn lat_lon_from_n(n: &Vec3<E>) -> (f64, f64) {
    let v = n.vector();
    (v.z.atan2(v.x.hypot(v.y)), v.y.atan2(v.x))
}

/// ECEF position of the point with n-vector `n` at height `h` [m] above the ellipsoid
/// (Gade (2010) eq. 22 in z-polar axes): the ellipsoid surface point with normal `n` plus `h n`.
pub fn n_and_h_to_ecef(n: &Vec3<E>, h: f64, ell: &Ellipsoid) -> Vec3<E> {
    let v = n.vector();
    let b = ell.b();
    let a = ell.a;
    // Surface point: [a^2 n_x, a^2 n_y, b^2 n_z] / sqrt(a^2 (n_x^2 + n_y^2) + b^2 n_z^2).
    let denom = (a * a * (v.x * v.x + v.y * v.y) + b * b * v.z * v.z).sqrt();
    let s = Vector3::new(a * a * v.x, a * a * v.y, b * b * v.z) / denom;
    Vec3::from_vector(s + v * h)
}

/// n-vector and height of an ECEF position, by Gade's exact closed-form solution (Gade (2010)
/// eq. 23 and its appendix; no iteration). Valid at the poles and on the equator; errors for
/// points inside the ellipsoid's evolute (within ~43 km of the centre for WGS-84) and for
/// heights outside `[MIN_HEIGHT, MAX_HEIGHT]`.
pub fn ecef_to_n_and_h(p: &Vec3<E>, ell: &Ellipsoid) -> Result<Position, PositionError> {
    if !p.is_finite() {
        return Err(PositionError::NotFinite);
    }
    let v = p.vector();
    let a = ell.a;
    let e2 = ell.e2();
    let e4 = e2 * e2;
    let rho2 = v.x * v.x + v.y * v.y;
    let pp = rho2 / (a * a);
    let q = (1.0 - e2) / (a * a) * v.z * v.z;
    let r = (pp + q - e4) / 6.0;
    if e2 == 0.0 {
        // Sphere: the n-vector is the direction, the height the distance minus the radius.
        let norm = v.norm();
        if norm < 1e-9 * a {
            return Err(PositionError::NearEarthCentre);
        }
        return finish(Vec3::from_vector(v / norm), norm - a);
    }
    if r <= 0.0 {
        return Err(PositionError::NearEarthCentre);
    }
    let s = e4 * pp * q / (4.0 * r * r * r);
    let t = (1.0 + s + (s * (2.0 + s)).sqrt()).cbrt();
    let u = r * (1.0 + t + 1.0 / t);
    let vv = (u * u + e4 * q).sqrt();
    let w = e2 * (u + vv - q) / (2.0 * vv);
    let k = (u + vv + w * w).sqrt() - w;
    let rho = rho2.sqrt();
    let d = k * rho / (k + e2);
    let dz = d.hypot(v.z);
    let f = k / (k + e2);
    let n = Vector3::new(f * v.x, f * v.y, v.z) / dz;
    let n = Vec3::from_vector(n / n.norm());
    let h = (k + e2 - 1.0) / k * dz;
    if !(MIN_HEIGHT..=MAX_HEIGHT).contains(&h) {
        return finish(n, h);
    }
    // One residual correction: the closed form loses a few units of the last place in
    // `k + e2 - 1`; the residual between `p` and the forward conversion of the result is split
    // into a height part (along n) and a horizontal part (an n-vector turn over the radius of
    // curvature). This brings the round trip to the rounding level of the ECEF coordinates.
    let residual = *p - n_and_h_to_ecef(&n, h, ell);
    let dh = residual.dot(&n);
    let radii = ell.radii(n.get(2));
    let horizontal = residual - n * dh;
    // The meridian and transverse radii differ by < 1 %: the correction is ~1e-9 m, so the
    // choice changes it by ~1e-11 m.
    let n = n + horizontal * (1.0 / (radii.transverse + h));
    finish(n * (1.0 / n.norm()), h + dh)
}

fn finish(n: Vec3<E>, h: f64) -> Result<Position, PositionError> {
    if !(MIN_HEIGHT..=MAX_HEIGHT).contains(&h) {
        return Err(PositionError::HeightOutOfRange { height_m: h });
    }
    if !n.is_finite() || !h.is_finite() {
        return Err(PositionError::NearEarthCentre);
    }
    Ok(Position { n_eb_e: n, h })
}

/// `c_en`: north-east-down axes at the point with n-vector `n` (Gade (2010) eqs. 9-11).
/// East is `unit(z_e x n)`; exactly at a pole, where east is undefined, the axes of longitude 0
/// are used (north points along -x_e at the North Pole).
pub fn c_en_from_n(n: &Vec3<E>) -> Rot<E, N> {
    let nv = n.vector();
    let z = Vector3::new(0.0, 0.0, 1.0);
    let e = z.cross(nv);
    let east = if e.norm() > 1e-15 {
        e.normalize()
    } else {
        Vector3::new(0.0, 1.0, 0.0)
    };
    let north = nv.cross(&east);
    let down = -nv;
    Rot::from_matrix_unchecked(Matrix3::from_columns(&[north, east, down]))
}

/// `c_el` of the wander-azimuth frame at n-vector `n` whose x axis is turned by `wander` [rad]
/// from north towards east: `c_el = c_en * Rz(wander)`.
pub fn c_el_from_n_and_wander(n: &Vec3<E>, wander: f64) -> Rot<E, L> {
    let c_en = c_en_from_n(n);
    Rot::from_matrix_unchecked(c_en.matrix() * rot_z(wander))
}

/// n-vector of the point under L: minus L's z axis decomposed in E (the third column of `c_el`).
#[inline]
pub fn n_from_c_el(c_el: &Rot<E, L>) -> Vec3<E> {
    let m = c_el.matrix();
    Vec3::new(-m[(0, 2)], -m[(1, 2)], -m[(2, 2)])
}

/// `c_nl` (rotation about the common down axis by the wander angle).
#[inline]
pub fn c_nl_from_c_el(c_el: &Rot<E, L>) -> Rot<N, L> {
    c_en_from_n(&n_from_c_el(c_el)).transpose() * *c_el
}

/// Wander angle [rad]: the angle from north to L's x axis, positive towards east (output only;
/// at a pole it refers to the longitude-0 convention of [`c_en_from_n`]).
pub fn wander_from_c_el(c_el: &Rot<E, L>) -> f64 {
    let c = c_nl_from_c_el(c_el);
    let m = c.matrix();
    m[(1, 0)].atan2(m[(0, 0)])
}

impl Position {
    /// Position from geodetic latitude, longitude [rad] and height [m]. A latitude beyond
    /// +-pi/2 is an error (it would fold over the pole); any finite longitude is taken modulo
    /// 2 pi.
    pub fn from_lat_lon(lat: f64, lon: f64, h: f64) -> Result<Self, PositionError> {
        if !(lat.is_finite() && lon.is_finite() && h.is_finite()) {
            return Err(PositionError::NotFinite);
        }
        if lat.abs() > core::f64::consts::FRAC_PI_2 {
            return Err(PositionError::LatitudeOutOfRange {
                lat_deg: lat.to_degrees(),
            });
        }
        finish(n_from_lat_lon(lat, lon), h)
    }

    /// Position from an n-vector (normalised here, without overflow or underflow for any
    /// finite components: scaled by its largest component first) and height [m].
    pub fn from_n(n: Vector3<f64>, h: f64) -> Result<Self, PositionError> {
        if !(n.iter().all(|x| x.is_finite()) && h.is_finite()) {
            return Err(PositionError::NotFinite);
        }
        let big = n.amax();
        if big == 0.0 {
            return Err(PositionError::ZeroNVector);
        }
        let scaled = n / big;
        let norm = scaled.norm();
        finish(Vec3::from_vector(scaled / norm), h)
    }

    /// Position from an ECEF vector on WGS-84.
    pub fn from_ecef(p: &Vec3<E>) -> Result<Self, PositionError> {
        ecef_to_n_and_h(p, &Ellipsoid::WGS84)
    }

    /// ECEF vector `r_eb_e` on WGS-84 [m].
    pub fn ecef(&self) -> Vec3<E> {
        n_and_h_to_ecef(&self.n_eb_e, self.h, &Ellipsoid::WGS84)
    }

    /// [`delta_n`] on WGS-84: `other` relative to this position in its north, east, down [m].
    pub fn delta_n_to(&self, other: &Position) -> Vec3<N> {
        delta_n(
            &self.n_eb_e,
            self.h,
            &other.n_eb_e,
            other.h,
            &Ellipsoid::WGS84,
        )
    }

    /// Latitude and longitude [rad].
    pub fn lat_lon(&self) -> (f64, f64) {
        lat_lon_from_n(&self.n_eb_e)
    }
}

/// Delta position `p_ab_e` from A to B (Gade (2010), Example 1): exact, on any ellipsoid.
pub fn delta_e(n_ea_e: &Vec3<E>, h_a: f64, n_eb_e: &Vec3<E>, h_b: f64, ell: &Ellipsoid) -> Vec3<E> {
    n_and_h_to_ecef(n_eb_e, h_b, ell) - n_and_h_to_ecef(n_ea_e, h_a, ell)
}

/// Delta position `p_ab_n` from A to B in A's north, east, down axes (Gade (2010), Example 1):
/// [`delta_e`] turned into N at A. At a pole, north is that of longitude 0 ([`c_en_from_n`]).
pub fn delta_n(n_ea_e: &Vec3<E>, h_a: f64, n_eb_e: &Vec3<E>, h_b: f64, ell: &Ellipsoid) -> Vec3<N> {
    c_en_from_n(n_ea_e).transpose() * delta_e(n_ea_e, h_a, n_eb_e, h_b, ell)
}

/// Position B from position A and the delta `p_ab_e` (Gade (2010), Example 2).
pub fn add_delta_e(
    n_ea_e: &Vec3<E>,
    h_a: f64,
    p_ab_e: &Vec3<E>,
    ell: &Ellipsoid,
) -> Result<Position, PositionError> {
    ecef_to_n_and_h(&(n_and_h_to_ecef(n_ea_e, h_a, ell) + *p_ab_e), ell)
}

/// Distance from `n` to the nearer pole on a sphere of the Earth's mean radius [m]: the
/// angle between `n` and the pole's axis (exact to the last bit near the pole, where the
/// north direction is undefined), times 6371 km. For limits such as "within 10 m of a pole"
/// (`1 - |n_z|` falls as the square of the distance: a limit of 10 m written on it held
/// within 11.3 km).
pub fn pole_distance_m(n: &Vec3<E>) -> f64 {
    let v = n.into_vector();
    v.x.hypot(v.y).atan2(v.z.abs()) * 6.371e6
}

/// Great-circle (surface) angle between two n-vectors [rad], well conditioned for all angles
/// (Gade (2010) eq. 16): `atan2(|n_a x n_b|, n_a . n_b)`.
pub fn great_circle_angle(n_a: &Vec3<E>, n_b: &Vec3<E>) -> f64 {
    n_a.cross(n_b).norm().atan2(n_a.dot(n_b))
}

/// Destination on a sphere from `n_a`, initial azimuth [rad from north towards east] and
/// surface angle `angle` = distance / radius [rad] (Gade's Example 8). Errors at the poles,
/// where the azimuth is undefined.
pub fn destination_on_sphere(
    n_a: &Vec3<E>,
    azimuth: f64,
    angle: f64,
) -> Result<Vec3<E>, PositionError> {
    let z = Vec3::<E>::new(0.0, 0.0, 1.0);
    let east = z.cross(n_a);
    let en = east.norm();
    if en < 1e-15 {
        return Err(PositionError::ZeroNVector);
    }
    let east = east * (1.0 / en);
    let north = n_a.cross(&east);
    let d = north * azimuth.cos() + east * azimuth.sin();
    Ok(*n_a * angle.cos() + d * angle.sin())
}

/// Intersection of the great circles through (a1, a2) and (b1, b2), the one of the two
/// antipodal solutions nearer to `a1` (Gade's Example 9). Errors if the circles coincide.
pub fn great_circle_intersection(
    a1: &Vec3<E>,
    a2: &Vec3<E>,
    b1: &Vec3<E>,
    b2: &Vec3<E>,
) -> Result<Vec3<E>, PositionError> {
    let c = a1.cross(a2).cross(&b1.cross(b2));
    let norm = c.norm();
    if norm < 1e-15 {
        return Err(PositionError::ZeroNVector);
    }
    let c = c * (1.0 / norm);
    Ok(if c.dot(a1) < 0.0 { -c } else { c })
}

/// Signed cross-track angle [rad] of `b` from the great circle through `a1` and `a2`
/// (positive to the right of the direction a1 -> a2; Gade's Example 10). Multiply by the radius
/// for the surface distance; the sine of the angle times the radius is the Euclidean one.
pub fn cross_track_angle(a1: &Vec3<E>, a2: &Vec3<E>, b: &Vec3<E>) -> f64 {
    let c = a1.cross(a2);
    let c = c * (1.0 / c.norm());
    -(c.dot(b).clamp(-1.0, 1.0)).asin()
}
