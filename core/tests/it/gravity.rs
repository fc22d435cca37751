//! Normal gravity at latitudes 0, 45, 90 deg and heights 0, 10 km against WGS-84 values
//! computed independently here: Somigliana's formula in its other form,
//! `gamma = (a gamma_e cos^2 lat + b gamma_p sin^2 lat) / sqrt(a^2 cos^2 lat + b^2 sin^2 lat)`,
//! with the published WGS-84 polar gravity gamma_p = 9.8321849378 m/s^2 and the published
//! m = 0.00344978650684 (NIMA TR8350.2 Table 3.4), then the TR8350.2 height series eq. 4-3.

use aidnav_core::earth::{gravity_e, gravity_l, normal_gravity};
use aidnav_core::nvector::{Position, c_el_from_n_and_wander};

const A: f64 = 6_378_137.0;
const B: f64 = 6_356_752.314_2;
const F: f64 = 1.0 / 298.257_223_563;
const GAMMA_E: f64 = 9.780_325_335_9;
const GAMMA_P: f64 = 9.832_184_937_8;
const M: f64 = 0.003_449_786_506_84;

fn independent(lat_deg: f64, h: f64) -> f64 {
    let (s, c) = lat_deg.to_radians().sin_cos();
    let g0 = (A * GAMMA_E * c * c + B * GAMMA_P * s * s) / (A * A * c * c + B * B * s * s).sqrt();
    g0 * (1.0 - 2.0 / A * (1.0 + F + M - 2.0 * F * s * s) * h + 3.0 / (A * A) * h * h)
}

#[test]
fn normal_gravity_matches_independent_wgs84() {
    for lat in [0.0f64, 45.0, 90.0] {
        for h in [0.0, 10_000.0] {
            let got = normal_gravity(lat.to_radians().sin(), h);
            let want = independent(lat, h);
            assert!(
                (got - want).abs() < 1e-9,
                "lat {lat} h {h}: {got} vs {want}"
            );
        }
    }
    // Published end points: equatorial and polar normal gravity.
    assert!((normal_gravity(0.0, 0.0) - GAMMA_E).abs() < 1e-12);
    assert!((normal_gravity(1.0, 0.0) - GAMMA_P).abs() < 1e-9);
    // Free-air gradient near the surface is about -3.086e-6 s^-2.
    let grad = (normal_gravity(0.5, 10.0) - normal_gravity(0.5, 0.0)) / 10.0;
    assert!((grad + 3.086e-6).abs() < 0.01e-6, "{grad}");
}

#[test]
fn gravity_points_down_along_the_normal_at_the_pole() {
    let pos = Position::from_lat_lon(90f64.to_radians(), 0.0, 0.0).unwrap();
    let g_e = gravity_e(&pos.n_eb_e, 0.0);
    assert!((g_e.get(2) + GAMMA_P).abs() < 1e-9);
    let c_el = c_el_from_n_and_wander(&pos.n_eb_e, 1.0);
    let g_l = gravity_l(&c_el, 0.0);
    assert!((g_l.get(2) - GAMMA_P).abs() < 1e-9 && g_l.get(0) == 0.0 && g_l.get(1) == 0.0);
}

/// An independent plain implementation of the WGS-84 normal field: its potential in closed
/// form (Hofmann-Wellenhof and Moritz, Physical Geodesy, eq. 2-126:
/// `U = GM/E atan(E/u) + omega^2 a^2 q/(2 q_0) (sin^2 beta - 1/3) + omega^2 (u^2 + E^2)
/// cos^2 beta / 2`), differentiated numerically (central differences of 20 m in ECEF x and z: rounding in U
/// makes 1 m steps worse, the truncation error of 20 m is below 1e-10 m/s^2).
mod potential {
    const A: f64 = 6_378_137.0;
    const F: f64 = 1.0 / 298.257_223_563;
    const GM: f64 = 3.986_004_418e14;
    const OMEGA: f64 = 7.292_115e-5;

    fn b() -> f64 {
        A * (1.0 - F)
    }
    /// `q = [(1 + 3/x^2) atan(x) - 3/x] / 2`, `x = E/u`. Far out its terms cancel to 1e-8,
    /// so it is summed here from the series of `atan`: the terms of `atan(x)` and of
    /// `3 atan(x) / x^2` taken in pairs of equal power (the closed form where x is large).
    fn q(u: f64, e: f64) -> f64 {
        let x = e / u;
        if x > 0.3 {
            return 0.5 * ((1.0 + 3.0 / (x * x)) * x.atan() - 3.0 / x);
        }
        let mut sum = 0.0;
        let mut k = 1;
        loop {
            // atan's term x^(2k+1)/(2k+1) and 3/x^2 times its next one, x^(2k+3)/(2k+3).
            let pow = x.powi(2 * k + 1);
            let sign = if k % 2 == 1 { -1.0 } else { 1.0 };
            let t = sign * pow * (1.0 / (2 * k + 1) as f64 - 3.0 / (2 * k + 3) as f64);
            sum += t;
            if t.abs() < 1e-30 || k > 40 {
                break;
            }
            k += 1;
        }
        0.5 * sum
    }
    /// U at ECEF (x, 0, z).
    fn u_at(x: f64, z: f64) -> f64 {
        let e = (A * A - b() * b()).sqrt();
        // u from the confocal ellipsoid through the point: x^2/(u^2+E^2) + z^2/u^2 = 1.
        let d = x * x + z * z - e * e;
        let u2 = 0.5 * (d + (d * d + 4.0 * e * e * z * z).sqrt());
        let u = u2.sqrt();
        let sin_beta = z / u;
        let cos2 = 1.0 - sin_beta * sin_beta;
        GM / e * (e / u).atan()
            + 0.5 * OMEGA * OMEGA * A * A * q(u, e) / q(b(), e) * (sin_beta * sin_beta - 1.0 / 3.0)
            + 0.5 * OMEGA * OMEGA * (u2 + e * e) * cos2
    }
    /// Gravity (the gradient of U) as north and down components at geodetic latitude and
    /// height.
    pub fn gravity_ne(lat_deg: f64, h: f64) -> (f64, f64) {
        let (s, c) = lat_deg.to_radians().sin_cos();
        let e2 = F * (2.0 - F);
        let n = A / (1.0 - e2 * s * s).sqrt();
        let (x, z) = ((n + h) * c, (n * (1.0 - e2) + h) * s);
        let d = 20.0;
        let gx = (u_at(x + d, z) - u_at(x - d, z)) / (2.0 * d);
        let gz = (u_at(x, z + d) - u_at(x, z - d)) / (2.0 * d);
        (-gx * s + gz * c, -(gx * c + gz * s))
    }
    /// Point mass plus J2 (Groves (2013) eq. 2.142) plus centrifugal, north and down.
    pub fn j2_ne(lat_deg: f64, h: f64) -> (f64, f64) {
        const J2: f64 = 1.082_629_821_313e-3;
        let (s, c) = lat_deg.to_radians().sin_cos();
        let e2 = F * (2.0 - F);
        let n = A / (1.0 - e2 * s * s).sqrt();
        let (x, z) = ((n + h) * c, (n * (1.0 - e2) + h) * s);
        let r = x.hypot(z);
        let k = 1.5 * J2 * (A / r).powi(2);
        let zr2 = (z / r).powi(2);
        let gx = -GM / r.powi(3) * x * (1.0 + k * (1.0 - 5.0 * zr2)) + OMEGA * OMEGA * x;
        let gz = -GM / r.powi(3) * z * (1.0 + k * (3.0 - 5.0 * zr2));
        (-gx * s + gz * c, -(gx * c + gz * s))
    }
}

/// Heights from -100 km to 100 000 km (the supported range).
fn heights() -> Vec<f64> {
    let mut h = vec![
        -100_000.0, -11_000.0, 0.0, 10_000.0, 20_000.0, 25_000.0, 30_000.0,
    ];
    let mut x = 50_000.0;
    while x < 1e8 {
        h.push(x);
        x *= 1.7;
    }
    h.push(35_786_000.0);
    h.push(1e8);
    h
}

#[test]
fn gravity_matches_an_independent_closed_form_from_minus_100_km_to_100_000_km() {
    use aidnav_core::earth::{EXACT_MIN_HEIGHT, SERIES_MAX_HEIGHT, normal_gravity_ne};
    let mut worst = [0.0f64; 3];
    for lat in [-90.0, -60.0, -33.3, 0.0, 10.0, 45.0, 78.0, 89.999, 90.0] {
        for h in heights() {
            let (n, d) = normal_gravity_ne(f64::to_radians(lat).sin(), h);
            let (pn, pd) = potential::gravity_ne(lat, h);
            let err = (n - pn).hypot(d - pd);
            if h <= SERIES_MAX_HEIGHT {
                // The height series along the normal (the horizontal part neglected): within
                // the series' own accuracy of the closed form.
                let want = independent(lat, h);
                assert!(
                    (d - want).abs() < 1e-9,
                    "lat {lat} h {h}: series {d} vs {want}"
                );
                let bound = 2e-4 * (h.abs() / SERIES_MAX_HEIGHT).max(1e-3) + 1e-6;
                assert!(
                    err < bound,
                    "lat {lat} h {h}: {err} m/s^2 from the closed form"
                );
                worst[0] = worst[0].max(err);
            } else if h >= EXACT_MIN_HEIGHT {
                assert!(
                    err < 1e-8 + 1e-8 * d.abs(),
                    "lat {lat} h {h}: ({n}, {d}) vs potential ({pn}, {pd})"
                );
                worst[1] = worst[1].max(err);
                // And against point mass + J2, whose neglected J4 term fades with height.
                if h >= 1e6 {
                    let (jn, jd) = potential::j2_ne(lat, h);
                    // Relative to the gravitation (the net vector vanishes at geostationary
                    // height over the equator).
                    let g = 3.986e14 / (6.378e6 + h).powi(2);
                    let rel = (n - jn).hypot(d - jd) / g;
                    // J4 (-2.37e-6) acts through 5 J4 (a/r)^4 at most.
                    let bound = 1.2e-5 * (6.378e6 / (6.357e6 + h)).powi(4) + 1e-9;
                    assert!(
                        rel < bound,
                        "lat {lat} h {h}: {rel} from point mass + J2 (bound {bound})"
                    );
                    worst[2] = worst[2].max(rel);
                }
            } else {
                // The blend lies between the series and the closed form.
                let series = independent(lat, h);
                let bound = (series - pd).abs() + pn.abs() + 1e-9;
                assert!(err <= bound, "lat {lat} h {h}: {err} > {bound}");
            }
        }
    }
    println!(
        "normal gravity: series within {:.2e} m/s^2 of the closed form up to 20 km; closed form within {:.2e} m/s^2 of the differentiated potential from 30 km to 1e8 m; point mass + J2 within {:.2e} relative from 1000 km (the J4 term)",
        worst[0], worst[1], worst[2]
    );
    // Issue 14's numbers: at 1e8 m gravitation is about 0.035 m/s^2, and over the equator
    // the centrifugal term wins (net 0.53 m/s^2 away from the Earth).
    let (_, d) = normal_gravity_ne(0.0, 1e8);
    assert!((d + 0.531).abs() < 0.002, "{d}");
    let (n, d) = normal_gravity_ne(1.0, 1e8);
    assert!(n.abs() < 1e-12 && (d - 0.0352).abs() < 0.0005, "{n} {d}");
}

#[test]
fn gravity_is_continuous_through_the_blend_and_points_down_the_normal_on_the_ellipsoid() {
    use aidnav_core::earth::{normal_gravity_exact_ne, normal_gravity_ne};
    for lat in [0.0f64, 30.0, 60.0, 90.0] {
        let s = lat.to_radians().sin();
        // On the ellipsoid the closed form is Somigliana's value, along the normal.
        let (n, d) = normal_gravity_exact_ne(s, 0.0);
        assert!(
            n.abs() < 1e-9 && (d - independent(lat, 0.0)).abs() < 1e-9,
            "{lat}: {n} {d}"
        );
        // No step larger than the gradient allows across 10 m anywhere in 15..35 km.
        let mut h = 15_000.0;
        let mut prev = normal_gravity_ne(s, h);
        while h < 35_000.0 {
            h += 10.0;
            let g = normal_gravity_ne(s, h);
            let step = (g.0 - prev.0).hypot(g.1 - prev.1);
            assert!(step < 4e-5, "lat {lat} h {h}: step {step}");
            prev = g;
        }
    }
}

#[test]
fn gravity_vectors_in_l_and_e_agree_with_the_north_down_components() {
    use aidnav_core::earth::normal_gravity_ne;
    use aidnav_core::frames::Vec3;
    for (lat, lon, h, wander) in [
        (45.0, 10.0, 5e6, 0.7),
        (-89.9, -179.9, 1e8, -2.0),
        (0.0, 90.0, 4e7, 0.0),
    ] {
        let pos = Position::from_lat_lon(f64::to_radians(lat), f64::to_radians(lon), h).unwrap();
        let c_el = c_el_from_n_and_wander(&pos.n_eb_e, wander);
        let c_en = aidnav_core::nvector::c_en_from_n(&pos.n_eb_e);
        let (gn, gd) = normal_gravity_ne(pos.n_eb_e.get(2), h);
        let g_e = gravity_e(&pos.n_eb_e, h);
        let g_n: Vec3<aidnav_core::frames::N> = c_en.transpose() * g_e;
        assert!(
            (g_n.get(0) - gn).abs() < 1e-12
                && g_n.get(1).abs() < 1e-12
                && (g_n.get(2) - gd).abs() < 1e-12
        );
        let g_l = gravity_l(&c_el, h);
        let back = c_el * g_l;
        assert!(
            (back - g_e).norm() < 1e-12,
            "{lat}: {:?} vs {:?}",
            back,
            g_e
        );
    }
}
