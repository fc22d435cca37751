//! Statistics of the lat/lon/h -> ECEF -> n-vector/h round trip over 200 000 random points per
//! height band (the numbers quoted in the README). Run:
//! `cargo run --release -p aidnav-core --example roundtrip_stats`.
use aidnav_core::nvector::{Position, great_circle_angle};
fn main() {
    let mut worst = [(0.0f64, 0.0f64); 4];
    let mut surf: Vec<f64> = Vec::new();
    let mut seed = 12345u64;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for band in 0..4 {
        let (h0, h1) = [(-11e3, 10e3), (10e3, 1e6), (1e6, 1e7), (1e7, 4e7)][band];
        for _ in 0..200000 {
            let lat = (rnd() * 180.0 - 90.0).to_radians();
            let lon = (rnd() * 360.0 - 180.0).to_radians();
            let h = h0 + rnd() * (h1 - h0);
            let p = Position::from_lat_lon(lat, lon, h).unwrap();
            let e = p.ecef();
            let b = Position::from_ecef(&e).unwrap();
            let hz = great_circle_angle(&p.n_eb_e, &b.n_eb_e) * e.norm();
            worst[band].0 = worst[band].0.max(hz);
            worst[band].1 = worst[band].1.max((b.h - h).abs());
            if band == 0 {
                surf.push(hz.max((b.h - h).abs()));
            }
        }
    }
    surf.sort_by(f64::total_cmp);
    let n = surf.len();
    println!(
        "surface band: median {:.2e} p99 {:.2e} p99.99 {:.2e} fraction < 1e-9 m: {:.5}",
        surf[n / 2],
        surf[n * 99 / 100],
        surf[n * 9999 / 10000],
        surf.iter().filter(|&&e| e < 1e-9).count() as f64 / n as f64
    );
    println!("worst (horizontal, vertical) per height band: {worst:?}");
}
