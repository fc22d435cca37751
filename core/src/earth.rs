//! WGS-84 earth model: ellipsoid, normal gravity, radii of curvature, the latitude-free
//! horizontal curvature in L, and the Earth rate.
//!
//! Nothing here takes latitude as input: the sine of latitude is the z component of the
//! n-vector (`n_eb_e.z`), and `cos(lat)` times the north direction in L is the horizontal part
//! of the Earth's polar axis decomposed in L, which is smooth at the poles.

use nalgebra::{Matrix2, Vector2, Vector3};

use crate::frames::{E, L, Rot, Vec3};

/// Earth rotation rate relative to the inertial frame, WGS-84 [rad/s].
pub const OMEGA_IE: f64 = 7.292115e-5;
/// Earth's gravitational constant including the atmosphere, WGS-84 [m^3/s^2].
pub const GM: f64 = 3.986004418e14;
/// Normal gravity at the equator, WGS-84 [m/s^2].
pub const GAMMA_E: f64 = 9.7803253359;
/// Somigliana's constant k = (b gamma_p)/(a gamma_e) - 1, WGS-84 [-].
pub const SOMIGLIANA_K: f64 = 0.00193185265241;

/// Lowest height the navigation core accepts [m] (the deepest ocean is -11 km; this leaves room
/// for a diverged vertical channel to be reported rather than silently folded).
pub const MIN_HEIGHT: f64 = -100_000.0;
/// Highest height the navigation core accepts [m] (beyond geostationary orbit).
pub const MAX_HEIGHT: f64 = 100_000_000.0;

/// A reference ellipsoid of revolution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipsoid {
    /// Semi-major axis [m].
    pub a: f64,
    /// Flattening [-].
    pub f: f64,
}

impl Ellipsoid {
    /// WGS-84.
    pub const WGS84: Ellipsoid = Ellipsoid {
        a: 6_378_137.0,
        f: 1.0 / 298.257_223_563,
    };
    /// WGS-72 (used by Gade's Example 2).
    pub const WGS72: Ellipsoid = Ellipsoid {
        a: 6_378_135.0,
        f: 1.0 / 298.26,
    };
    /// A sphere of radius `r` [m].
    pub const fn sphere(r: f64) -> Ellipsoid {
        Ellipsoid { a: r, f: 0.0 }
    }
    /// Semi-minor axis b = a (1 - f) [m].
    #[inline]
    pub fn b(&self) -> f64 {
        self.a * (1.0 - self.f)
    }
    /// First eccentricity squared e^2 = f (2 - f) [-].
    #[inline]
    pub fn e2(&self) -> f64 {
        self.f * (2.0 - self.f)
    }
}

/// Radii of curvature at a point with `sin(lat) = sin_lat`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Radii {
    /// Meridian radius of curvature R_N = a (1 - e^2) / W^3 [m].
    pub meridian: f64,
    /// Transverse (prime vertical) radius of curvature R_E = a / W [m].
    pub transverse: f64,
}

impl Ellipsoid {
    /// Radii of curvature from `sin(lat)` (Groves (2013) eqs. 2.105-2.106).
    pub fn radii(&self, sin_lat: f64) -> Radii {
        let e2 = self.e2();
        let w2 = 1.0 - e2 * sin_lat * sin_lat;
        let w = w2.sqrt();
        Radii {
            meridian: self.a * (1.0 - e2) / (w2 * w),
            transverse: self.a / w,
        }
    }
}

/// Normal gravity by Somigliana's closed formula on the ellipsoid with the WGS-84
/// second-order height series (NIMA TR8350.2 eqs. 4-1 and 4-3):
///
/// `gamma_0 = gamma_e (1 + k sin^2 lat) / sqrt(1 - e^2 sin^2 lat)`,
/// `gamma_h = gamma_0 [1 - 2/a (1 + f + m - 2 f sin^2 lat) h + 3 h^2 / a^2]`,
/// `m = omega^2 a^2 b / GM`.
///
/// The series is accurate to about 1e-7 m/s^2 at 10 km and 1e-6 m/s^2 at 20 km, and is used
/// up to [`SERIES_MAX_HEIGHT`] (and below the ellipsoid, as the normal field's downward
/// continuation); [`normal_gravity_ne`] uses the closed form above it.
pub fn normal_gravity_series(sin_lat: f64, h: f64) -> f64 {
    let ell = Ellipsoid::WGS84;
    let s2 = sin_lat * sin_lat;
    let e2 = ell.e2();
    let gamma0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / (1.0 - e2 * s2).sqrt();
    let m = OMEGA_IE * OMEGA_IE * ell.a * ell.a * ell.b() / GM;
    let a = ell.a;
    gamma0 * (1.0 - 2.0 / a * (1.0 + ell.f + m - 2.0 * ell.f * s2) * h + 3.0 * h * h / (a * a))
}

/// Highest height at which the height series [`normal_gravity_series`] is used [m].
pub const SERIES_MAX_HEIGHT: f64 = 20_000.0;
/// Lowest height from which the closed form [`normal_gravity_exact_ne`] alone is used [m];
/// between [`SERIES_MAX_HEIGHT`] and this the two are blended smoothly.
pub const EXACT_MIN_HEIGHT: f64 = 30_000.0;

/// The WGS-84 normal gravity vector in closed form, valid at every height above the
/// ellipsoid (gravitation of the level ellipsoid plus the centrifugal acceleration), as its
/// north and down components at geodetic `sin(lat)` and height `h` [m/s^2].
///
/// In ellipsoidal-harmonic coordinates `(u, beta)` (NIMA TR8350.2 eqs. 4-5 to 4-8;
/// Hofmann-Wellenhof and Moritz, Physical Geodesy, section 2.9), with the linear eccentricity
/// `E = sqrt(a^2 - b^2)` (`q'` is evaluated as a series, see `q_series`):
///
/// ```text
/// u^2        = (r^2 - E^2)/2 [1 + sqrt(1 + 4 E^2 z^2 / (r^2 - E^2)^2)]
/// tan beta   = z sqrt(u^2 + E^2) / (u sqrt(x^2 + y^2))
/// w          = sqrt((u^2 + E^2 sin^2 beta) / (u^2 + E^2))
/// q          = [(1 + 3 u^2/E^2) atan(E/u) - 3 u/E] / 2,   q_0 = q at u = b
/// q'         = 3 (1 + u^2/E^2) [1 - (u/E) atan(E/u)] - 1
/// gamma_u    = -[GM/(u^2 + E^2) + omega^2 a^2 E q'/((u^2 + E^2) q_0) (sin^2 beta/2 - 1/6)
///                - omega^2 u cos^2 beta] / w
/// gamma_beta = [omega^2 a^2 q/(sqrt(u^2 + E^2) q_0) - omega^2 sqrt(u^2 + E^2)]
///                sin beta cos beta / w
/// ```
///
/// `gamma_beta` is the gradient of the normal potential along the unit vector of increasing
/// `beta`, `(-sqrt(u^2 + E^2) sin beta, u cos beta) / (w sqrt(u^2 + E^2))` in the meridian
/// plane (the sign of TR8350.2's `gamma_beta` depends on its axis convention; the test checks
/// this one against the differentiated potential).
///
/// On the ellipsoid its magnitude is Somigliana's formula and it is normal to the surface.
pub fn normal_gravity_exact_ne(sin_lat: f64, h: f64) -> (f64, f64) {
    let ell = Ellipsoid::WGS84;
    let (a, b, e2) = (ell.a, ell.b(), ell.e2());
    let s = sin_lat.clamp(-1.0, 1.0);
    let c = (1.0 - s * s).max(0.0).sqrt();
    // The point in its meridian plane (x horizontal, z along the polar axis).
    let r_e = a / (1.0 - e2 * s * s).sqrt();
    let x = (r_e + h) * c;
    let z = (r_e * (1.0 - e2) + h) * s;
    let big_e2 = a * a - b * b;
    let big_e = big_e2.sqrt();
    let d = x * x + z * z - big_e2;
    let u2 = 0.5 * (d + (d * d + 4.0 * big_e2 * z * z).sqrt());
    let u = u2.sqrt();
    let ue = (u2 + big_e2).sqrt();
    let (ta, tb) = (z * ue, u * x);
    let n = ta.hypot(tb);
    let (sb, cb) = if n > 0.0 {
        (ta / n, tb / n)
    } else {
        (1.0, 0.0)
    };
    let w = ((u2 + big_e2 * sb * sb) / (u2 + big_e2)).sqrt();
    let (q0, _) = q_series(big_e / b);
    let (q, qp) = q_series(big_e / u);
    let om2 = OMEGA_IE * OMEGA_IE;
    let g_u = -(GM / (u2 + big_e2)
        + om2 * a * a * big_e * qp / ((u2 + big_e2) * q0) * (0.5 * sb * sb - 1.0 / 6.0)
        - om2 * u * cb * cb)
        / w;
    let g_b = (om2 * a * a * q / (ue * q0) - om2 * ue) * sb * cb / w;
    // Unit vectors of u and beta in the meridian plane (x, z).
    let e_u = (u * cb / ue / w, sb / w);
    let e_b = (-sb / w, u * cb / ue / w);
    let gx = g_u * e_u.0 + g_b * e_b.0;
    let gz = g_u * e_u.1 + g_b * e_b.1;
    // Local down is -(cos lat, sin lat), north (-sin lat, cos lat).
    let down = -(gx * c + gz * s);
    let north = -gx * s + gz * c;
    (north, down)
}

/// `q` and `q'` of [`normal_gravity_exact_ne`] as series in `x = E/u`, which the closed
/// forms lose to cancellation far out (at 1e8 m, `q` is 1e-8 of its terms):
/// `q = sum_{m>=1} (-1)^(m+1) 2m x^(2m+1) / ((2m+1)(2m+3))`,
/// `q' = sum_{m>=1} (-1)^(m+1) 6 x^(2m) / ((2m+1)(2m+3))` (from the series of `atan x`).
/// Over the supported heights `x < 0.085`: 12 terms reach the rounding level.
fn q_series(x: f64) -> (f64, f64) {
    let x2 = x * x;
    let (mut q, mut qp) = (0.0, 0.0);
    let mut p = x2; // x^(2m)
    let mut sign = 1.0;
    for m in 1..=12 {
        let mf = m as f64;
        let den = (2.0 * mf + 1.0) * (2.0 * mf + 3.0);
        q += sign * 2.0 * mf * p * x / den;
        qp += sign * 6.0 * p / den;
        p *= x2;
        sign = -sign;
    }
    (q, qp)
}

/// Normal gravity (gravitation plus centrifugal) at geodetic `sin(lat)` and height `h`, as
/// its north and down components [m/s^2], valid from [`MIN_HEIGHT`] to [`MAX_HEIGHT`]: the
/// height series along the ellipsoid normal up to [`SERIES_MAX_HEIGHT`] (its horizontal part,
/// the curvature of the normal plumb line, is neglected there, by the simulator as well: about
/// 8e-6 m/s^2 per km of height at 45 deg, 8e-5 m/s^2 at 10 km, 1.6e-4 m/s^2 at 20 km and
/// 8e-4 m/s^2 at -100 km; measured with the closed form), the closed form
/// [`normal_gravity_exact_ne`] from [`EXACT_MIN_HEIGHT`], and a smooth blend between them.
/// Far out the centrifugal term wins: beyond geostationary height over the equator the down
/// component is negative (the net vector points away from the Earth).
pub fn normal_gravity_ne(sin_lat: f64, h: f64) -> (f64, f64) {
    if h <= SERIES_MAX_HEIGHT {
        return (0.0, normal_gravity_series(sin_lat, h));
    }
    let exact = normal_gravity_exact_ne(sin_lat, h);
    if h >= EXACT_MIN_HEIGHT {
        return exact;
    }
    // Smoothstep weight: continuous with a continuous first derivative at both ends.
    let t = (h - SERIES_MAX_HEIGHT) / (EXACT_MIN_HEIGHT - SERIES_MAX_HEIGHT);
    let wgt = t * t * (3.0 - 2.0 * t);
    let series = normal_gravity_series(sin_lat, h);
    (wgt * exact.0, (1.0 - wgt) * series + wgt * exact.1)
}

/// The down component of normal gravity [m/s^2] (see [`normal_gravity_ne`]): below
/// [`SERIES_MAX_HEIGHT`] Somigliana's formula with the TR8350.2 height series. `sin_lat` is the
/// z component of the n-vector; `h` the height above the ellipsoid [m].
pub fn normal_gravity(sin_lat: f64, h: f64) -> f64 {
    normal_gravity_ne(sin_lat, h).1
}

/// Gravity (gravitation plus centrifugal) decomposed in L: [`normal_gravity_ne`], down along
/// +z of L and north along the horizontal part of the polar axis in L (the north component
/// vanishes at the poles, where that direction is undefined).
#[inline]
pub fn gravity_l(c_el: &Rot<E, L>, h: f64) -> Vec3<L> {
    let sin_lat = sin_lat_of(c_el);
    let (g_n, g_d) = normal_gravity_ne(sin_lat, h);
    if g_n == 0.0 {
        return Vec3::new(0.0, 0.0, g_d);
    }
    let m = c_el.matrix();
    // The polar axis in L is the third row of c_el; its horizontal part is cos(lat) north.
    let p = Vector2::new(m[(2, 0)], m[(2, 1)]);
    let cos_lat = p.norm();
    if cos_lat < 1e-12 {
        return Vec3::new(0.0, 0.0, g_d);
    }
    let k = g_n / cos_lat;
    Vec3::new(k * p.x, k * p.y, g_d)
}

/// Gravity decomposed in E (see [`gravity_l`]).
#[inline]
pub fn gravity_e(n_eb_e: &Vec3<E>, h: f64) -> Vec3<E> {
    let (g_n, g_d) = normal_gravity_ne(n_eb_e.get(2), h);
    let down = *n_eb_e * (-g_d);
    if g_n == 0.0 {
        return down;
    }
    // North: the polar axis less its part along n, over cos(lat).
    let n = n_eb_e.vector();
    let north = Vector3::new(-n.z * n.x, -n.z * n.y, 1.0 - n.z * n.z);
    let cos_lat = north.norm();
    if cos_lat < 1e-12 {
        return down;
    }
    down + Vec3::from_vector(north * (g_n / cos_lat))
}

/// `sin(lat)` of the point under L: the n-vector is minus L's z axis, so
/// `sin(lat) = n_z = -c_el[2][2]`.
#[inline]
pub fn sin_lat_of(c_el: &Rot<E, L>) -> f64 {
    -c_el.matrix()[(2, 2)]
}

/// Earth rate omega_ie decomposed in E [rad/s].
#[inline]
pub fn earth_rate_e() -> Vec3<E> {
    Vec3::new(0.0, 0.0, OMEGA_IE)
}

/// Earth rate omega_ie decomposed in L [rad/s]: `c_le * [0, 0, omega]`, i.e. omega times the
/// third row of `c_el`.
#[inline]
pub fn earth_rate_l(c_el: &Rot<E, L>) -> Vec3<L> {
    c_el.transpose() * earth_rate_e()
}

/// The horizontal curvature tensor `K` of the ellipsoid at height `h`, decomposed in the
/// horizontal axes of L: the transport rate is `omega_el_l (x, y) = -K (z_l x v_eb_l)`.
///
/// In N it is `diag(1/(R_E + h), 1/(R_N + h))`. In L it is formed without latitude:
/// `K = I/(R_E + h) + c (cos^2(lat) I - p p^T)`, with `p` the horizontal part of the polar axis
/// in L (`|p| = cos lat`, pointing north) and
/// `c = (a e^2 / W^3) / ((R_N + h)(R_E + h))`, because
/// `1/(R_N + h) - 1/(R_E + h) = c cos^2(lat)` and `cos^2(lat) e_east e_east^T = cos^2 I - p p^T`.
pub fn curvature_l(c_el: &Rot<E, L>, h: f64) -> Matrix2<f64> {
    let ell = Ellipsoid::WGS84;
    let m = c_el.matrix();
    // Polar axis z_e decomposed in L is the third row of c_el.
    let p = Vector2::new(m[(2, 0)], m[(2, 1)]);
    let sin_lat = -m[(2, 2)];
    let e2 = ell.e2();
    let w2 = 1.0 - e2 * sin_lat * sin_lat;
    let w3 = w2 * w2.sqrt();
    let r = ell.radii(sin_lat);
    let rn_h = r.meridian + h;
    let re_h = r.transverse + h;
    let c = (ell.a * e2 / w3) / (rn_h * re_h);
    let cos2 = p.norm_squared();
    Matrix2::identity() * (1.0 / re_h + c * cos2) - p * p.transpose() * c
}

/// Transport rate omega_el_l: the angular rate of L relative to E, decomposed in L [rad/s].
/// Its z component is zero (the wander-azimuth frame does not rotate about its vertical relative
/// to E). Valid everywhere including the poles.
pub fn transport_rate_l(c_el: &Rot<E, L>, h: f64, v_eb_l: &Vec3<L>) -> Vec3<L> {
    let k = curvature_l(c_el, h);
    let v = v_eb_l.vector();
    // z_l x v = (-v_y, v_x, 0)
    let w = -(k * Vector2::new(-v.y, v.x));
    Vec3::new(w.x, w.y, 0.0)
}

/// The vertical unit vector of L (down) as a plain vector, for formulas in L.
pub fn down_l() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipsoid_constants() {
        let e = Ellipsoid::WGS84;
        assert!((e.b() - 6_356_752.314_245).abs() < 1e-6);
        assert!((e.e2() - 0.006_694_379_990_14).abs() < 1e-14);
    }

    #[test]
    fn curvature_in_l_equals_the_ned_radii_rotated_by_the_wander_angle() {
        use crate::nvector::{c_el_from_n_and_wander, n_from_lat_lon};
        use crate::rotation::rot_z;
        for lat_deg in [-89.0f64, -45.0, 0.0, 30.0, 60.0, 89.99] {
            for wander in [0.0, 0.8, -2.5] {
                let n = n_from_lat_lon(lat_deg.to_radians(), 1.0);
                let c_el = c_el_from_n_and_wander(&n, wander);
                let h = 1234.0;
                let r = Ellipsoid::WGS84.radii(lat_deg.to_radians().sin());
                let k_n = Matrix2::new(1.0 / (r.transverse + h), 0.0, 0.0, 1.0 / (r.meridian + h));
                let c_nl = rot_z(wander).fixed_view::<2, 2>(0, 0).into_owned();
                let k_l_want = c_nl.transpose() * k_n * c_nl;
                let k_l = curvature_l(&c_el, h);
                assert!(
                    (k_l - k_l_want).amax() < 1e-22,
                    "lat {lat_deg} wander {wander}"
                );
            }
        }
    }

    #[test]
    fn transport_rate_is_smooth_through_the_pole() {
        use crate::nvector::{c_el_from_n_and_wander, n_from_lat_lon};
        let v = Vec3::<L>::new(100.0, -50.0, 1.0);
        let pole = c_el_from_n_and_wander(&n_from_lat_lon(core::f64::consts::FRAC_PI_2, 0.0), 0.3);
        let w = transport_rate_l(&pole, 0.0, &v);
        // At the pole both radii are a^2/b: omega = (v_y, -v_x, 0) / (a^2/b).
        let r = Ellipsoid::WGS84.a.powi(2) / Ellipsoid::WGS84.b();
        assert!((w.get(0) - (-50.0) / r).abs() < 1e-18);
        assert!((w.get(1) + 100.0 / r).abs() < 1e-18);
        assert_eq!(w.get(2), 0.0);
    }

    #[test]
    fn radii_at_equator_and_pole() {
        let e = Ellipsoid::WGS84;
        let r0 = e.radii(0.0);
        assert!((r0.transverse - e.a).abs() < 1e-9);
        assert!((r0.meridian - e.a * (1.0 - e.e2())).abs() < 1e-9);
        let r90 = e.radii(1.0);
        // At the pole both radii are a^2 / b.
        let polar = e.a * e.a / e.b();
        assert!((r90.transverse - polar).abs() < 1e-6);
        assert!((r90.meridian - polar).abs() < 1e-6);
    }
}
