#!/usr/bin/env python3
"""Mutation check of the core math (issue 16): apply one small deliberate error at a time to
the navigation equations, the Earth model, the error model, the update and the smoother, run
the tests that should catch it, and report whether they did (killed) or not (survived).

Not part of CI: every mutant needs a rebuild (about 1-3 min each here). Run from the
repository's root:

    python3 scripts/mutants.py            # every mutant
    python3 scripts/mutants.py 3 7        # mutants 3 and 7 only
    python3 scripts/mutants.py --list     # the list

Each mutation replaces one exact snippet (it must occur exactly once in its file, so a
refactoring that moves it makes the script fail loudly instead of testing nothing); the file
is restored afterwards, also on Ctrl-C. A mutant is killed when the test command exits
non-zero (a test failed or the code no longer compiles: a compile error is reported apart and
does not count as killed). The result table is printed and written to
target/mutants-result.md.
"""

import subprocess
import sys
import time
from pathlib import Path

# (description, file, original snippet, mutated snippet, test filters of `aidnav-core`'s
# integration suite `it` that are expected to catch it)
MUTANTS = [
    (
        "strapdown: Coriolis term with 1x instead of 2x the Earth rate",
        "core/src/strapdown.rs",
        "let coriolis = (r.omega_ie_l * 2.0 + r.omega_el_l).cross(v_mid);",
        "let coriolis = (r.omega_ie_l * 1.0 + r.omega_el_l).cross(v_mid);",
        ["strapdown_analytic", "simulator"],
    ),
    (
        "strapdown: sculling correction with the wrong sign",
        "core/src/strapdown.rs",
        "dv + dth.cross(&dv) * 0.5 + (pth.cross(&dv) + pdv.cross(&dth)) * (1.0 / 12.0),",
        "dv - dth.cross(&dv) * 0.5 + (pth.cross(&dv) + pdv.cross(&dth)) * (1.0 / 12.0),",
        ["strapdown_analytic", "simulator"],
    ),
    (
        "strapdown: L-frame rotation applied the wrong way (frame error)",
        "core/src/strapdown.rs",
        "exp_so3(&-zeta.into_vector()) * s0.c_lb.matrix() * exp_so3(alpha.vector());",
        "exp_so3(&zeta.into_vector()) * s0.c_lb.matrix() * exp_so3(alpha.vector());",
        ["strapdown_analytic", "simulator"],
    ),
    (
        "strapdown: height integrated with the down velocity's sign flipped",
        "core/src/strapdown.rs",
        "let h = s0.h - 0.5 * (s0.v_eb_l.get(2) + v1.get(2)) * dt;",
        "let h = s0.h + 0.5 * (s0.v_eb_l.get(2) + v1.get(2)) * dt;",
        ["strapdown_analytic", "simulator"],
    ),
    (
        "earth: normal gravity without the free-air height term's factor 2",
        "core/src/earth.rs",
        "gamma0 * (1.0 - 2.0 / a * (1.0 + ell.f + m - 2.0 * ell.f * s2) * h + 3.0 * h * h / (a * a))",
        "gamma0 * (1.0 - 1.0 / a * (1.0 + ell.f + m - 2.0 * ell.f * s2) * h + 3.0 * h * h / (a * a))",
        ["gravity", "strapdown_analytic"],
    ),
    (
        "earth: transport rate with the wrong sign",
        "core/src/earth.rs",
        "let w = -(k * Vector2::new(-v.y, v.x));",
        "let w = k * Vector2::new(-v.y, v.x);",
        ["strapdown_analytic", "simulator", "gravity"],
    ),
    (
        "error model: velocity-attitude coupling -[f x] with the wrong sign",
        "core/src/filter/engine/propagation.rs",
        "f.add(vel, att, &(-skew(&f_l)));",
        "f.add(vel, att, &skew(&f_l));",
        ["error_state", "estimator"],
    ),
    (
        "error model: vertical gravity-gradient term (2 w_s^2 on down) missing",
        "core/src/filter/engine/propagation.rs",
        "&Matrix3::from_diagonal(&Vector3::new(-ws2, -ws2, 2.0 * ws2)),",
        "&Matrix3::from_diagonal(&Vector3::new(-ws2, -ws2, 0.0 * ws2)),",
        ["error_state", "estimator"],
    ),
    (
        "update: Joseph form without the K R K^T term",
        "core/src/filter/engine/update.rs",
        "self.p = &m_p - (&m_p * hm.transpose()) * k.transpose() + &k * &r * k.transpose();",
        "self.p = &m_p - (&m_p * hm.transpose()) * k.transpose();",
        ["estimator", "smoother"],
    ),
    (
        "update: Kalman gain halved (a wrong factor in K)",
        "core/src/filter/engine/update.rs",
        "let k = chol.solve(&pht.transpose()).transpose();",
        "let k = chol.solve(&pht.transpose()).transpose() * 0.5;",
        ["estimator"],
    ),
    (
        "smoother: covariance update with the wrong sign",
        "core/src/smoother/mod.rs",
        "let mut ps = p_plus + &a * (ps_next - p_minus) * a.transpose();",
        "let mut ps = p_plus - &a * (ps_next - p_minus) * a.transpose();",
        ["smoother"],
    ),
    (
        "smoother: the gain's transition matrix left out (A = P+ P-^-1)",
        "core/src/smoother/mod.rs",
        "let x = &l_inv * (phi * p_plus);",
        "let x = &l_inv * p_plus;",
        ["smoother"],
    ),
    (
        "DVL model: lever-arm term omega x l with the wrong sign",
        "core/src/filter/models/mod.rs",
        "let v_body = c_bl * v + w.cross(&lever);",
        "let v_body = c_bl * v - w.cross(&lever);",
        ["estimator", "error_state"],
    ),
    (
        "n-vector: delta north-east-down from B to A instead of A to B",
        "core/src/nvector.rs",
        "c_en_from_n(n_ea_e).transpose() * delta_e(n_ea_e, h_a, n_eb_e, h_b, ell)",
        "c_en_from_n(n_ea_e).transpose() * delta_e(n_eb_e, h_b, n_ea_e, h_a, ell)",
        ["gade_examples", "align"],
    ),
    (
        "position model: lever-arm attitude column -[l x] with the wrong sign",
        "core/src/filter/models/fixes.rs",
        "h.set3(0, at.layout.att, &(-skew(&cl)), dim);",
        "h.set3(0, at.layout.att, &skew(&cl), dim);",
        ["estimator"],
    ),
    (
        "smoother: the smoothed correction with the wrong sign",
        "core/src/smoother/mod.rs",
        "let ds = &a * ahead;",
        "let ds = -(&a * ahead);",
        ["smoother"],
    ),
    (
        "error model: position rotation by the transport rate with the wrong sign",
        "core/src/filter/engine/propagation.rs",
        "f.add(pos, pos, &(-skew(&omega_el)));",
        "f.add(pos, pos, &skew(&omega_el));",
        ["error_state", "estimator"],
    ),
    (
        "error model: Coriolis in the velocity error with 1x instead of 2x the Earth rate",
        "core/src/filter/engine/propagation.rs",
        "f.add(vel, vel, &(-skew(&(omega_ie * 2.0 + omega_el))));",
        "f.add(vel, vel, &(-skew(&(omega_ie * 1.0 + omega_el))));",
        ["error_state", "estimator"],
    ),
    (
        "smoother: a correction not carried back to before it (bookkeeping of finish)",
        "core/src/smoother/mod.rs",
        "self.ahead += dx;",
        "let _ = dx;",
        ["smoother"],
    ),
    (
        "smoother: the reset's inverse left out of the smoothed covariance",
        "core/src/smoother/mod.rs",
        "att.transform_cov(&mut self.ps_ahead, &g_inv);",
        "let _ = &g_inv;",
        ["smoother", "land::car_monte_carlo_short"],
    ),
    (
        "smoother: the filter's reset G instead of its inverse",
        "core/src/smoother/mod.rs",
        'let g_inv = g.try_inverse().expect("I + [c x]/2 is invertible");',
        "let g_inv = g;",
        ["smoother", "land::car_monte_carlo_short"],
    ),
    (
        "filter: no attitude reset after an update",
        "core/src/filter/engine/update.rs",
        "att.transform_cov(&mut self.p, &attitude_reset(&att.get(&dx)));",
        "let _ = (att, attitude_reset(&att.get(&dx)));",
        ["error_state"],
    ),
    (
        "attitude reset with the opposite sign",
        "core/src/filter/error_state.rs",
        "nalgebra::Matrix3::identity() + crate::rotation::skew(c) * 0.5",
        "nalgebra::Matrix3::identity() - crate::rotation::skew(c) * 0.5",
        ["error_state"],
    ),
]
# The first form of mutant 14 (c_en instead of its transpose) does not compile: the frame
# types (Rot<E, N> times a Vec3<E> gives no Vec3<N>) reject it, which is what they are for.


def run(cmd, log):
    with open(log, "w") as f:
        return subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode


def main():
    args = sys.argv[1:]
    if args == ["--list"]:
        for i, m in enumerate(MUTANTS, 1):
            print(f"{i:2}. {m[0]} ({m[1]}; tests: {', '.join(m[4])})")
        return 0
    pick = [int(a) for a in args] if args else list(range(1, len(MUTANTS) + 1))
    Path("target").mkdir(exist_ok=True)
    # Every snippet is checked before anything is changed.
    for i in pick:
        desc, file, old, _, _ = MUTANTS[i - 1]
        n = Path(file).read_text().count(old)
        if n != 1:
            print(f"mutant {i} ({desc}): the snippet occurs {n} times in {file}", file=sys.stderr)
            return 2
    rows = []
    for i in pick:
        desc, file, old, new, tests = MUTANTS[i - 1]
        p = Path(file)
        text = p.read_text()
        t0 = time.time()
        try:
            p.write_text(text.replace(old, new, 1))
            log = f"target/mutant-{i}.log"
            build = run(
                ["cargo", "test", "-p", "aidnav-core", "--test", "it", "--no-run"], log
            )
            if build != 0:
                verdict = "compile error (not counted)"
            else:
                code = run(
                    ["cargo", "test", "-p", "aidnav-core", "--test", "it", "--", *tests],
                    log,
                )
                if code == 0:
                    verdict = "SURVIVED"
                else:
                    failed = [
                        l.split()[1]
                        for l in Path(log).read_text().splitlines()
                        if l.startswith("test ") and l.endswith("FAILED")
                    ]
                    verdict = f"killed ({len(failed)} failed, e.g. {failed[0] if failed else '?'})"
        finally:
            p.write_text(text)
        dt = time.time() - t0
        rows.append((i, desc, verdict))
        print(f"{i:2}. {desc}: {verdict} [{dt:.0f} s]", flush=True)
    out = ["| # | mutation | result |", "|---|---|---|"]
    out += [f"| {i} | {d} | {v} |" for i, d, v in rows]
    Path("target/mutants-result.md").write_text("\n".join(out) + "\n")
    print("\n".join(out))
    survived = [r for r in rows if r[2] == "SURVIVED"]
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
