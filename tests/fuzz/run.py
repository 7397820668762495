"""Coverage-guided fuzzing of every target in ``tests/fuzz/targets.py`` with atheris.

    python -m tests.fuzz.run [--runs N] [--max-time-s S] [--target NAME]... [--timeout-s S]

Each target runs in its own process under atheris (libFuzzer): our parsers
and their libraries are instrumented so the fuzzer steers towards new
branches, from a seed corpus of valid input.  An input that raises is a
crash, one that takes longer than ``--timeout-s`` a hang; libFuzzer stops at
the first of either and saves it under ``tests/fuzz/artifacts/``.  On a
loaded host a stall of the whole machine can pass for a hang, so a hang is
run again on its own: it counts only if it is still slow (else it is
reported as a host stall).  The
figures (inputs run, crashes, hangs, seconds) are printed and written to
``tests/bench/results/fuzz.json``.

Atheris builds from a wheel for CPython 3.11 on Linux x86-64 (``deploy/setup
--dev`` installs it); ``tests/test_fuzz.py`` runs the same targets briefly
through hypothesis in the test suite.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "tests" / "bench" / "results" / "fuzz.json"
ARTIFACTS = REPO / "tests" / "fuzz" / "artifacts"


def seed_corpus(name: str) -> list[bytes]:
    """Valid input of each target, so the fuzzer starts from what a link carries."""
    from shared.board import ImuFrame, encode_frame
    from tests.fuzz.targets import KINDS, _base_message, _epoch_bytes

    params = bytes(range(1, 9))
    if name == "frames":
        f = ImuFrame(1000, 7, (1, 2, 3), (4, 5, 6), (7, 8, 9), 1)
        return [params, params + encode_frame(f), params + encode_frame(f)[:17] + b"\xa5\x5a"]
    if name in ("nmea", "ubx"):
        wire, _ = _epoch_bytes(name, 5, -0.3)
        return [params, params + wire, params + wire[:40] + b"\n" + wire[40:]]
    if name == "messages":
        import msgpack
        out = []
        for i, kind in enumerate(KINDS):
            out.append(bytes([i, 1]) + msgpack.packb(_base_message(kind)))
            out.append(bytes([i, 0, 1]))
        return out
    return [params]


def worker(name: str, runs: int, timeout_s: float, corpus_dir: str, max_time_s: int):
    """Runs inside the child process: atheris over one target; never returns."""
    import atheris
    import numpy  # noqa: F401 - imported first: numpy's own code is not worth steering into

    with atheris.instrument_imports():
        import services.acquisition.core_imu  # noqa: F401
        import services.acquisition.core_port  # noqa: F401 - splitter, NMEA, UBX
        import shared.board  # noqa: F401
        import shared.messages  # noqa: F401
    from tests.fuzz import targets  # the harness itself is not instrumented
    target = targets.TARGETS[name]
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    atheris.Setup([sys.argv[0], f"-runs={runs}", f"-max_total_time={max_time_s}",
                   f"-timeout={max(1, int(timeout_s))}",
                   "-rss_limit_mb=4096", "-max_len=4096", "-print_final_stats=1",
                   f"-artifact_prefix={ARTIFACTS}/{name}-", corpus_dir], target)
    atheris.Fuzz()


def _rerun_s(name: str, path: Path, timeout_s: float) -> float:
    """Seconds one saved input takes on its own, in a fresh process (inf: still hangs)."""
    code = ("import sys, time; from tests.fuzz.targets import TARGETS; "
            "data = open(sys.argv[2], 'rb').read(); t0 = time.perf_counter()\n"
            "try:\n    TARGETS[sys.argv[1]](data)\nexcept Exception:\n    pass\n"
            "print(time.perf_counter() - t0)")
    try:
        done = subprocess.run([sys.executable, "-c", code, name, str(path)], cwd=REPO,
                              capture_output=True, text=True, timeout=3 * timeout_s)
        return float(done.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        return float("inf")


def fuzz(name: str, runs: int, timeout_s: float, max_time_s: int) -> dict:
    with tempfile.TemporaryDirectory() as corpus:
        for i, data in enumerate(seed_corpus(name)):
            Path(corpus, f"seed{i}").write_bytes(data)
        before = set(ARTIFACTS.glob(f"{name}-*")) if ARTIFACTS.is_dir() else set()
        t0 = time.monotonic()
        proc = subprocess.run(
            [sys.executable, "-m", "tests.fuzz.run", "--worker", name, "--runs", str(runs),
             "--timeout-s", str(timeout_s), "--corpus", corpus, "--max-time-s",
             str(max_time_s)],
            cwd=REPO, env=os.environ | {"PYTHONHASHSEED": "0"}, capture_output=True,
            text=True)
        wall_s = time.monotonic() - t0
        coverage = len(list(Path(corpus).iterdir()))
    log = proc.stderr
    done = re.search(r"Done (\d+) runs in (\d+) second", log)
    executed = re.search(r"stat::number_of_executed_units:\s*(\d+)", log)
    new = sorted(set(ARTIFACTS.glob(f"{name}-*")) - before) if ARTIFACTS.is_dir() else []
    crashes = [str(p.relative_to(REPO)) for p in new if "timeout-" not in p.name]
    timeouts = [p for p in new if "timeout-" in p.name]
    hangs = [str(p.relative_to(REPO)) for p in timeouts if _rerun_s(name, p, timeout_s) > timeout_s]
    stalls = len(timeouts) - len(hangs)
    cov = re.findall(r"cov: (\d+) ft: (\d+)", log)
    return {"target": name, "inputs": int(executed.group(1)) if executed else
            (int(done.group(1)) if done else None),
            "completed": done is not None and proc.returncode == 0,
            "crashes": len(crashes), "hangs": len(hangs), "host_stalls": stalls,
            "artifacts": crashes + hangs,
            "wall_s": round(wall_s, 1),
            "inputs_per_s": round(int(done.group(1)) / wall_s) if done else None,
            "coverage_edges": int(cov[-1][0]) if cov else None,
            "corpus_files": coverage, "returncode": proc.returncode,
            "log_tail": log.strip().splitlines()[-6:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1_000_000, help="inputs per target")
    ap.add_argument("--target", action="append",
                    help="only these targets (repeatable; default all)")
    ap.add_argument("--timeout-s", type=float, default=10.0,
                    help="an input slower than this is a hang")
    ap.add_argument("--max-time-s", type=int, default=0,
                    help="stop a target after this long even short of --runs (0: no limit)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--corpus", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker, args.runs, args.timeout_s, args.corpus,
               args.max_time_s)  # before any import
        return 0
    from tests.fuzz.targets import TARGETS  # noqa: E402 - the worker instruments it first

    unknown = sorted(set(args.target or []) - set(TARGETS))
    if unknown:
        ap.error(f"unknown targets {unknown} (targets: {', '.join(sorted(TARGETS))})")
    results = []
    for name in args.target or sorted(TARGETS):
        r = fuzz(name, args.runs, args.timeout_s, args.max_time_s)
        results.append(r)
        print(f"{name:<10} inputs {r['inputs']}  crashes {r['crashes']}  hangs {r['hangs']}  "
              f"{r['wall_s']} s ({r['inputs_per_s']}/s)  edges {r['coverage_edges']}"
              + ("" if r["completed"] else f"  STOPPED: {r['log_tail'][-1:]}"), flush=True)
    doc = {"command": f"python -m tests.fuzz.run --runs {args.runs}"
           + (f" --max-time-s {args.max_time_s}" if args.max_time_s else ""),
           "python": sys.version.split()[0], "timeout_s": args.timeout_s,
           "host": "2 cores shared with other developers' test runs", "targets": results}
    if RESULTS.is_file():  # a run of some targets keeps the others' last figures
        kept = json.loads(RESULTS.read_text()).get("targets", [])
        ran = {r["target"] for r in results}
        doc["targets"] = sorted([r for r in kept if r["target"] not in ran] + results,
                                key=lambda r: r["target"])
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {RESULTS.relative_to(REPO)}")
    return 0 if all(r["completed"] and not r["crashes"] and not r["hangs"]
                    for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
