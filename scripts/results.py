#!/usr/bin/env python3
"""Regenerate the README's results and check that they match (issue 16, item 3).

One command runs, for every subsection of the README's "Results", the tests, commands and
benchmarks that produce its numbers, and compares every number the subsection quotes with what
those commands print now:

    python3 scripts/results.py                  # every section except benchmarks and mutants
    python3 scripts/results.py --benches        # also the benchmarks (timings; long)
    python3 scripts/results.py --mutants        # also the mutation check (a rebuild per mutant)
    python3 scripts/results.py --only Smoother  # sections whose heading starts so
    python3 scripts/results.py --list           # the sections and their commands
    python3 scripts/results.py --reuse          # check against the last run's outputs

Each number in a section's text (outside code spans, which hold commands and names) is
classified:

- **measured**: a number the section's commands printed in this run, equal at the precision
  the README quotes it with (`0.50` matches 0.4978; `4.2e-15` matches 4.19e-15). Seeded
  accuracy numbers must match this way.
- **timing**: a number with a unit of time, memory or throughput (ns, us, ms, MB, ...) in a
  benchmark section; compared with the nearest printed value and reported with the ratio, never
  an error (the machine is shared and noisy).
- **input**: not printed, but written in the repository's tests, scenarios or sensor files (a
  setting, a scenario figure or a bar: `2 m`, `30 runs`, `1e-13`).
- **derived**: inside `<!-- derived -->` ... `<!-- /derived -->`: arithmetic on measured or
  given numbers (a bar of a third of a measured RMS, an f64 spacing, a scenario's stop times
  from its segment lengths) or a figure read from a data file, shown with what it comes from.
- **varies**: inside `<!-- varies -->` ... `<!-- /varies -->`: a count of a live run that
  depends on its timing (messages a late-connecting client received); like a timing.
- **exploratory**: inside `<!-- exploratory -->` ... `<!-- /exploratory -->` in the README: a
  statement of what an exploratory run found, marked as not measured by a command.
- **benchmark, not run**: inside `<!-- bench -->` ... `<!-- /bench -->` (a benchmark's
  output in a section of tests) when `--benches` is not given; checked when it is.
- **not reproduced**: none of these. Listed with the line it stands in; the script exits 3
  when there is any, so a README number without a command shows up loudly.

A command that fails makes the script exit 1 (its output is kept in target/results/). The
report is printed and written to target/results/report.md. Only the tests' printed lines are
compared, so a test prints what the README quotes (`cargo test ... -- --nocapture` shows the
same lines).
"""

import math
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "target" / "results"
# --reuse: check against the outputs of the last run (target/results/*.log) instead of
# running the commands again (for editing the README).
REUSE = "--reuse" in sys.argv


# A command whose test asserts a bar that the README states as not met: it must fail (exit
# non-zero); if it passes, the README is out of date and the script says so and fails.
NOT_MET = "not-met: "
# A benchmark inside a results section: run only with --benches; the section's numbers with a
# unit of time or memory are then timings.
BENCH = "bench: "


def it(filters):
    """The core integration suite with name filters."""
    return "cargo test -q -p aidnav-core --test it -- " + filters + " --nocapture"


def cli(filters):
    return "cargo test -q --test cli -- " + filters + " --nocapture"


def live(filters):
    return "cargo test -q --test live -- " + filters + " --nocapture"


# (README heading prefix, commands, kind: "test", "bench" (timings, run with --benches) or
# "mutants" (run with --mutants))
SECTIONS = [
    ("Strapdown against closed-form truth", ["cargo run -q --release -- strapdown-check"], "test"),
    ("Simulator", [it("simulator:: dataset::"), "cargo run -q --release -- simulate auv-survey -o target/results/auv-survey"], "test"),
    ("Estimator", [it("estimator::")], "test"),
    ("Smoother", [it("smoother::"), it("estimator::")], "test"),
    ("Export and report", [it("export::"), cli("export:: report::")], "test"),
    ("Alignment and preprocessing", [it("align:: preproc:: rest:: gating::a_recovery_inside_a_replay_is_counted_in_it"), cli("preproc:: kf_gins:: csv_mapping::"),
                                     live("a_car_without_a_rest_stream_detects_its_stands_live")], "test"),
    ("Real timing, late data", [it("timing:: error_state:: gating:: align::"), cli("rover::the_rover_from_kf_gins_text"),
                                cli("report::refused_imu_samples_make_the_report_red estimate::bad_estimator_settings")], "test"),
    ("Land vehicles in simulation", [it("land:: estimator::velocity_sensors_at_declared_rest"), NOT_MET + it("--ignored land::car_monte_carlo_30_runs"),
                                     it("--ignored land::car_monte_carlo_against_its_reference"),
                                     it("--ignored land::a_car_declared_at_rest_does_not_learn_its_heading"),
                                     it("--ignored land::a_car_found_at_rest_does_not_learn_its_heading"),
                                     NOT_MET + it("--ignored land::a_standing_car_does_not_learn_its_heading")], "test"),
    ("Real data: the NaveGo", [cli("rover::")], "test"),
    ("Recorded data, step by step", [cli("kf_gins::accelerometer_unit_mistakes kf_gins::the_reference_flag csv_mapping::gnss_values_out_of_range "
                                         "report::a_sensor_the_estimator_refused report::refused_imu_samples estimate::a_second_run_into "
                                         "report::measurements_before_a_chosen_start estimate::bad_estimator_settings estimate::the_pipeline_holds report::the_pipeline_writes csv_mapping::gnss_velocity_columns kf_gins::the_imu_model "
                                         "rover::a_track_without report::a_sensor_named_like csv_mapping::a_velocity_that rover::a_navego_velocity"),
                                     it("timing::a_failed_update_names_its_sensor")], "test"),
    ("Real-time service", [live(""), live("--ignored lock_step_twenty_runs"),
                           BENCH + "cargo bench -q --bench latency", BENCH + "cargo bench -q --bench archive"], "test"),
    ("Geodesy", [it("geodesy:: gravity:: gade_examples::"), "cargo run -q --release -p aidnav-core --example roundtrip_stats"], "test"),
    ("Damaged and crafted input", [it("hostile_dataset:: hostile_readers::"), cli("hostile::")], "test"),
    ("Mutation check", ["python3 scripts/mutants.py"], "mutants"),
    ("Benchmarks", ["cargo bench -q --bench core"], "bench"),
    ("Simulation throughput", ["cargo bench -q --bench sim"], "bench"),
    ("Filter benchmarks", ["cargo bench -q --bench filter"], "bench"),
    ("Smoother throughput and memory", [
        "cargo bench -q --bench filter",
        "cargo build -q --release && /usr/bin/time -v target/release/aidnav simulate auv-24h -o target/results/auv-24h",
        "/usr/bin/time -v target/release/aidnav estimate target/results/auv-24h/dataset.mcap -o target/results/auv-24h",
    ], "bench"),
]

NUMBER = re.compile(r"(?<![\w.\-/])[-+]?\d+(?:[ ,]\d{3})*(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.]*[a-zA-Z_]\w*\()")
TIMING_UNIT = re.compile(r"^\s*(ns|us|µs|ms|s|min|MB|GB|KB|kB|%\s+of\s+a\s+core|x|times|samples/s|/s)\b")


def sections(readme):
    """(heading, text) of each subsection of the Results."""
    start = readme.index("\n## Results")
    end = readme.index("\n## ", start + 5)
    body = readme[start:end]
    parts = re.split(r"\n### ", body)
    return [(p.split("\n", 1)[0], p.split("\n", 1)[1] if "\n" in p else "") for p in parts[1:]]


EXPLORATORY = re.compile(r"<!-- exploratory -->.*?<!-- /exploratory -->", re.S)
DERIVED = re.compile(r"<!-- derived -->.*?<!-- /derived -->", re.S)
VARIES = re.compile(r"<!-- varies -->.*?<!-- /varies -->", re.S)
BENCH_BLOCK = re.compile(r"<!-- bench -->.*?<!-- /bench -->", re.S)


def strip_code(text):
    text = EXPLORATORY.sub(" ", text)
    text = DERIVED.sub(" ", text)
    text = VARIES.sub(" ", text)
    text = re.sub(r"```.*?```", " ", text, flags=re.S)
    return re.sub(r"`[^`]*`", " ", text)


def parse(s):
    s = s.replace(",", "").replace(" ", "")
    return float(s)


def precision(s):
    """Half a unit in the last place the README quotes."""
    s = s.replace(",", "").replace(" ", "")
    m = re.match(r"[-+]?(\d+)(?:\.(\d+))?(?:[eE]([-+]?\d+))?$", s)
    decimals = len(m.group(2) or "")
    exp = int(m.group(3) or 0)
    return 0.5 * 10.0 ** (exp - decimals)


def line_of(text, at):
    return text[:at].rsplit("\n", 1)[-1] + text[at:].split("\n", 1)[0]


def column_header(text, at):
    """The header of the table column the number at `at` stands in ("" outside a table)."""
    before = text[:at].rsplit("\n", 1)[-1]
    if not before.lstrip().startswith("|"):
        return ""
    column = before.count("|") - 1
    lines = text[:at].split("\n")[:-1]
    header = before
    for line in reversed(lines):
        if not line.lstrip().startswith("|"):
            break
        header = line
    cells = header.strip().strip("|").split("|")
    return cells[column] if 0 <= column < len(cells) else ""


def numbers_in(text):
    out = []
    for m in NUMBER.finditer(text):
        raw = m.group(0).strip()
        # Names, not measurements: RFC 7946, issue 12, stop 18, WGS-84, ISO 8601.
        if re.search(r"(RFC|[Ii]ssues?|stop|ISO|WGS-|EPSG:?|seeds?)\s*$", text[max(0, m.start() - 8):m.start()]):
            continue
        try:
            v = parse(raw)
        except ValueError:
            continue
        out.append((raw, v, m.start(), m.end()))
    return out


def printed_values(output):
    vals = []
    for m in re.finditer(r"[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?", output):
        try:
            vals.append(float(m.group(0)))
        except ValueError:
            pass
    return vals


def source_literals():
    """Every number written in the tests, scenarios, sensor files and benchmarks."""
    lits = set()
    globs = ["core/tests/it/*.rs", "ipc-types/src/*.rs", "core/examples/*.rs", "tests/*.rs", "tests/cli/*.rs", "config/**/*.toml", "benches/*.rs",
             "core/src/sim/builtin.rs", "core/src/filter/settings.rs", "core/src/filter/config.rs"]
    for g in globs:
        for p in ROOT.glob(g):
            for m in re.finditer(r"(?<![\w.])\d+(?:_\d+)*(?:\.\d+)?(?:[eE][-+]?\d+)?", p.read_text(errors="replace")):
                try:
                    lits.add(float(m.group(0).replace("_", "")))
                except ValueError:
                    pass
    return lits


def matches(raw, v, values, percent):
    tol = precision(raw) * (1 + 1e-9)
    for y in values:
        for cand in (y, y * 100.0) if percent else (y,):
            if abs(cand - v) <= tol or abs(abs(cand) - abs(v)) <= tol:
                return True
    return False


def run(cmd):
    """(exit status as expected?, output, seconds); a NOT_MET command is expected to fail."""
    expect_fail = cmd.startswith(NOT_MET)
    cmd = cmd[len(NOT_MET):] if expect_fail else cmd
    OUT.mkdir(parents=True, exist_ok=True)
    name = re.sub(r"[^\w]+", "_", cmd)[:120]
    log = OUT / (name + ".log")
    if REUSE and log.exists():
        text = log.read_text()
        m = re.search(r"\n--- exit (-?\d+) ---$", text)
        code = int(m.group(1)) if m else (101 if "test result: FAILED" in text else 0)
        ok = expected_failure(text, code) if expect_fail else (code == 0)
        return ok, code, text + "\n" + time_v_lines(text), 0.0
    t0 = time.time()
    p = subprocess.run(cmd, shell=True, cwd=ROOT, capture_output=True, text=True)
    log.write_text(p.stdout + "\n--- stderr ---\n" + p.stderr + f"\n--- exit {p.returncode} ---")
    ok = expected_failure(p.stdout + p.stderr, p.returncode) if expect_fail else (p.returncode == 0)
    derived = time_v_lines(p.stderr)
    return ok, p.returncode, p.stdout + "\n" + p.stderr + "\n" + derived, time.time() - t0


def expected_failure(output, code):
    """A bar stated as not met fails as a test (not as a build or a crash)."""
    return code != 0 and "test result: FAILED" in output


def time_v_lines(stderr):
    """`/usr/bin/time -v`'s peak memory in MB and wall time in s, as the README quotes them."""
    out = []
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", stderr)
    if m:
        out.append(f"peak resident memory {int(m.group(1)) / 1024:.1f} MB")
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", stderr)
    if m:
        parts = [float(x) for x in m.group(1).split(":")]
        secs = sum(x * 60 ** i for i, x in enumerate(reversed(parts)))
        out.append(f"wall {secs:.0f} s")
    return "\n".join(out)


def main():
    args = sys.argv[1:]
    benches = "--benches" in args
    mutants = "--mutants" in args
    only = args[args.index("--only") + 1] if "--only" in args else None
    if "--list" in args:
        for h, cmds, kind in SECTIONS:
            print(f"{h} ({kind}):")
            for c in cmds:
                print(f"    {c}")
        return 0
    readme = (ROOT / "README.md").read_text()
    secs = sections(readme)
    lits = source_literals()
    cache = {}
    failed = []
    report = ["# README results, regenerated", ""]
    unreproduced = 0
    for heading, text in secs:
        # The longest matching prefix ("Smoother throughput" before "Smoother").
        spec = max((s for s in SECTIONS if heading.startswith(s[0])), key=lambda s: len(s[0]), default=None)
        if spec is None:
            n = len(numbers_in(strip_code(text)))
            if n and not only:
                unreproduced += n
                report.append(f"## {heading}\n\nno commands for this section in results.py: {n} numbers not reproduced\n")
            continue
        _, cmds, kind = spec
        is_bench = kind == "bench"
        if only and not heading.startswith(only):
            continue
        if (is_bench and not benches) or (kind == "mutants" and not mutants):
            report.append(f"## {heading}\n\nnot run (--{'benches' if is_bench else 'mutants'})\n")
            continue
        output = ""
        has_bench = any(c.startswith(BENCH) for c in cmds)
        for c in cmds:
            if c.startswith(BENCH):
                if not benches:
                    continue
                c = c[len(BENCH):]
            if c not in cache:
                print(f"running: {c}", flush=True)
                cache[c] = run(c)
                ok, code, _, secs_taken = cache[c]
                print(f"    exit {code}, {secs_taken:.0f} s", flush=True)
                if not ok:
                    failed.append(c + (" (passed: the bar is met now, update the README)" if c.startswith(NOT_MET) else ""))
            output += cache[c][2]
        values = printed_values(output)
        bench_text = " ".join(BENCH_BLOCK.findall(text))
        if not benches:
            # What only a benchmark prints (marked in the README) cannot be checked without it.
            text = BENCH_BLOCK.sub(" ", text)
        plain = strip_code(text)
        counts = {"measured": 0, "timing": 0, "input": 0, "derived": 0, "varies": 0, "exploratory": 0, "benchmark, not run": 0, "not reproduced": 0}
        if not benches:
            counts["benchmark, not run"] += len(numbers_in(strip_code(bench_text)))
        for block in EXPLORATORY.findall(text):
            counts["exploratory"] += len(numbers_in(block))
        for block in DERIVED.findall(text):
            counts["derived"] += len(numbers_in(block))
        for block in VARIES.findall(text):
            counts["varies"] += len(numbers_in(block))
        missing = []
        timings = []
        for raw, v, a, b in numbers_in(plain):
            after = plain[b:b + 20]
            percent = after.lstrip().startswith("%")
            if matches(raw, v, values, percent):
                counts["measured"] += 1
            elif ((is_bench or has_bench or "wall" in line_of(plain, a).lower()) and TIMING_UNIT.match(after)) \
                    or "wall" in column_header(plain, a).lower():
                # A number with a time or size unit in a benchmark's section or on a line about
                # wall time, or any number in a column about wall time (a rate from a timing).
                counts["timing"] += 1
                near = min(values, key=lambda y: abs(math.log(abs(y) + 1e-300) - math.log(abs(v) + 1e-300)), default=None)
                timings.append(f"{raw}{after.split()[0] if after.split() else ''} (nearest printed {near})")
            elif v in lits or abs(v) in lits:
                counts["input"] += 1
            else:
                counts["not reproduced"] += 1
                missing.append(f"- `{raw}` in: {line_of(plain, a).strip()[:160]}")
        unreproduced += counts["not reproduced"]
        report.append(f"## {heading}\n")
        report.append("commands: " + "; ".join(f"`{c}`" for c in cmds) + "\n")
        report.append(", ".join(f"{k} {n}" for k, n in counts.items()) + "\n")
        if timings:
            report.append("timings: " + "; ".join(timings) + "\n")
        if missing:
            report.append("not reproduced:\n" + "\n".join(missing) + "\n")
    text = "\n".join(report)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "report.md").write_text(text)
    print(text)
    if failed:
        print("failed commands: " + "; ".join(failed))
        return 1
    print(f"{unreproduced} numbers not reproduced (target/results/report.md)")
    return 3 if unreproduced else 0


if __name__ == "__main__":
    sys.exit(main())
