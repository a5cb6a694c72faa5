"""The long fuzzing run: every surface of `tests/fuzz` with many inputs, by hand.

The tests run each surface on 200 fixed inputs; this runs `--examples` fresh ones per surface (by
default 20,000, so the five surfaces make 10^5), counts the inputs each check really saw, and times each
one. A failure is any exception the property does not allow (hypothesis shrinks it to a minimal input,
printed), an input slower than `--slow-s`, or a hang: an input still running after `--hang-s` dumps
every thread's stack and ends the process (exit 1). The figures go to stdout and `docs/benchmarks/fuzz.md`.

Run: `.venv/bin/python benchmarks/fuzz.py [--examples N] [--surface NAME ...] [--seed S] [--no-doc]`.
"""

from __future__ import annotations

import argparse
import faulthandler
import multiprocessing
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, Phase, given, seed, settings

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))  # the surfaces live in the test package: `tests.fuzz.surfaces`

from tests.fuzz.strategies import MESSAGE_CLASSES  # noqa: E402
from tests.fuzz.surfaces import SURFACES, Surface, formatting_every_log  # noqa: E402

DOC = REPO_ROOT / "docs" / "benchmarks" / "fuzz.md"
DEFAULT_EXAMPLES = 20_000
GOAL_INPUTS = 100_000


@dataclass
class Tally:
    """What one surface's run saw."""

    name: str
    inputs: int = 0
    elapsed_s: float = 0.0
    slowest_s: float = 0.0
    slow: int = 0
    failures: list[str] = field(default_factory=list)

    @property
    def rate_per_s(self) -> float:
        """Inputs checked a second (generation included)."""
        return self.inputs / self.elapsed_s if self.elapsed_s > 0 else 0.0


def _timed(surface: Surface, tally: Tally, hang_s: float, slow_s: float) -> Callable[[Any], None]:
    def run(given_input: Any) -> None:
        tally.inputs += 1
        faulthandler.dump_traceback_later(hang_s, exit=True)  # a hang: every stack, then exit 1
        start = time.perf_counter()
        try:
            surface.check(given_input)
        finally:
            took = time.perf_counter() - start
            faulthandler.cancel_dump_traceback_later()
        tally.slowest_s = max(tally.slowest_s, took)
        if took > slow_s:
            tally.slow += 1

    return run


def fuzz(surface: Surface, examples: int, run_seed: int, hang_s: float, slow_s: float) -> Tally:
    """Run one surface for `examples` inputs; a failure is shrunk and recorded, not raised."""
    tally = Tally(surface.name)
    long_run = settings(
        max_examples=examples,
        deadline=None,  # timed here instead: hypothesis would re-run a slow input and call it flaky
        database=None,
        phases=[Phase.generate, Phase.shrink],
        suppress_health_check=list(HealthCheck),
    )
    test = seed(run_seed)(long_run(given(surface.inputs)(_timed(surface, tally, hang_s, slow_s))))
    start = time.monotonic()
    try:
        test()
    except Exception as exc:  # the property's failure, after shrinking: what the run is for
        tally.failures.append(f"{type(exc).__name__}: {str(exc)[:300]}")
    tally.elapsed_s = time.monotonic() - start
    if tally.slow:
        tally.failures.append(f"{tally.slow} inputs took longer than {slow_s:g} s")
    return tally


def _fuzz_chunk(task: tuple[str, int, int, float, float]) -> Tally:
    """One chunk of one surface, in a worker process (`--jobs`)."""
    name, examples, run_seed, hang_s, slow_s = task
    surface = next(s for s in SURFACES if s.name == name)
    with formatting_every_log():
        return fuzz(surface, examples, run_seed, hang_s, slow_s)


def merged(chunks: list[Tally]) -> Tally:
    """The chunks of one surface as one tally (their times add: the CPU time the surface took)."""
    tally = Tally(chunks[0].name)
    for chunk in chunks:
        tally.inputs += chunk.inputs
        tally.elapsed_s += chunk.elapsed_s
        tally.slowest_s = max(tally.slowest_s, chunk.slowest_s)
        tally.slow += chunk.slow
        tally.failures += chunk.failures
    return tally


def run_all(names: list[str], args: argparse.Namespace) -> list[Tally]:
    """Each surface in `--chunks` chunks, each of its own seed, spread over `--jobs` spawned workers."""
    chunks = max(args.chunks, args.jobs)
    per_chunk = -(-args.examples // chunks)
    tasks = [
        (name, per_chunk, args.seed + chunk, args.hang_s, args.slow_s)
        for name in names
        for chunk in range(chunks)
    ]
    done: dict[str, list[Tally]] = {name: [] for name in names}
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        for chunk in pool.imap_unordered(_fuzz_chunk, tasks):
            done[chunk.name].append(chunk)
            print(
                f"{chunk.name}: {chunk.inputs} inputs in {chunk.elapsed_s:.0f} s ({chunk.rate_per_s:.1f}/s), "
                f"slowest {chunk.slowest_s * 1000:.0f} ms, {len(chunk.failures)} failures",
                flush=True,
            )
            for failure in chunk.failures:
                print(f"  FAIL {failure}", flush=True)
    return [merged(done[name]) for name in names]


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True
        )
    except OSError:
        return "unknown"
    return out.stdout.strip() or "unknown"


def table(tallies: list[Tally]) -> str:
    """The figures as a fixed-width table."""
    lines = [
        f"{'surface':<14}{'inputs':>9}{'failures':>10}{'time s':>9}{'inputs/s':>10}{'slowest ms':>12}",
        "-" * 64,
    ]
    for t in tallies:
        lines.append(
            f"{t.name:<14}{t.inputs:>9}{len(t.failures):>10}{t.elapsed_s:>9.0f}{t.rate_per_s:>10.1f}"
            f"{t.slowest_s * 1000:>12.0f}"
        )
    total = sum(t.inputs for t in tallies)
    elapsed = sum(t.elapsed_s for t in tallies)
    failures = sum(len(t.failures) for t in tallies)
    lines.append("-" * 64)
    lines.append(f"{'total':<14}{total:>9}{failures:>10}{elapsed:>9.0f}{total / max(elapsed, 1e-9):>10.1f}")
    return "\n".join(lines)


def write_doc(
    path: Path, tallies: list[Tally], command: str, load: tuple[float, float, float], wall_s: float
) -> None:
    """docs/benchmarks/fuzz.md: how to run it, what each surface checks, the figures of this run."""
    total = sum(t.inputs for t in tallies)
    failures = [f"- {t.name}: {f}" for t in tallies for f in t.failures] or ["- none"]
    verdict = "PASS" if total >= GOAL_INPUTS and failures == ["- none"] else "FAIL"
    text = f"""# Fuzzing the trust boundary (`benchmarks/fuzz.py`)

Does any input another process or person can hand the daemon crash it, hang it, or end in a
traceback? Five surfaces, each fuzzed through the function the daemon calls on it (`tests/fuzz/surfaces.py`):

- **mavlink**: bytes as one UDP datagram or two stream reads, into the autopilot link
  (`MavlinkLink`) and the GCS link, signed and unsigned (`GcsLink`), through `MavlinkTransport.receive`
  and every message handler. Frames of all {len(MESSAGE_CLASSES)}
  messages of the dialect (the links' own types drawn more often), fields across their type's range with
  NaN and infinities, MAVLink 1 and 2, signed with the right key, a wrong one or none, replayed, then
  mutated (flipped, inserted, deleted bytes, cut short) among garbage; and random bytes. Property: nothing
  raises, no log call fails to format, the counters add up, and a GCS with a signing key hears nothing
  that was not signed with it.
- **sensor**: `parse_sensor_payload` then the ledger: JSON objects near a valid reading with any field
  wrong (NaN, `Infinity`, 6,000-digit integers, huge strings, nesting 5,000 deep, lone surrogates),
  any JSON, UTF-16, mutated and random bytes, at size limits of 64 B, 1 KB and 1 MB. Property: a
  `PayloadError` with its reason, or a reading the ledger accepts only finite and inside the workspace
  (or rejects by reason); the ledger balances.
- **map selector**: `parse_selector`: the four parameters with right and wrong values (Unicode digits,
  `nan`, `1e400`, 400-digit numbers), unknown and repeated ones, any text, selectors at the length
  limit. Property: a `MapSelectorError`, or a request in the documented ranges whose grid is finite.
- **cmd**: `parse_command`: the names and near misses, JSON commands with any value, any text and
  bytes, bodies at the 256-byte limit, unclosed nesting. Property: one of the three commands or a
  `QueryRejectedError` with its reason.
- **config**: `load_config` on a file (the default config with keys set to any value, added or removed,
  as TOML or as the JSON a parent resolves; mutated and random text and bytes; nesting and digits past
  the parsers' limits) with `--set` items and `MISSIOND_*` variables. Property: a `MissionConfig`, or a
  `ConfigError` that names the key or the file.

An input still running after `--hang-s` (60 s by default) dumps every stack and ends the run; one slower
than `--slow-s` (10 s) is a failure. The tests (`tests/fuzz/`) run the same properties on 200
derandomized inputs a surface.

```sh
.venv/bin/python benchmarks/fuzz.py [--examples N] [--surface NAME ...] [--seed S]   # exits 1 on a failure
```

## This run

`{command}` at commit `{_commit()}`, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} on
{os.cpu_count()} cores (the machine shared with other jobs: the rates are a loaded machine's), {wall_s:.0f} s
of wall time. `time s` is each surface's time summed over its chunks (one per worker), generation included.

```text
{table(tallies)}
```

Failures:

{chr(10).join(failures)}

Verdict: **{verdict}** (goal: {GOAL_INPUTS:,} inputs in all, no failure).

## Found and fixed by the harness

Each with its regression test in `tests/fuzz/`:

- sensor: a payload with an integer of more than 4,300 digits raised `ValueError` out of `json.loads`
  (reachable with `zenoh.max_payload_bytes` above about 4 KB): now a `malformed payload`.
- config: an integer past a float's range for a float key raised `OverflowError` (`1e400` written as
  digits), and for an int key with a range too (`math.isfinite` of an int); a file or `--set` value
  nested past the recursion limit raised `RecursionError`, and one with more than 4,300 digits
  `ValueError`; a JSON config that is not an object met `--set` with `AttributeError` / `TypeError`.
  All are now `ConfigError`s naming the key or the file. An empty key (`"" = 1`) or `--set =x` was
  refused without naming what was wrong: now shown quoted (`''`, `--set '=x'`).
- config, found by the first long run (1 of 20,244 config inputs): `--set .x=1` over a file whose
  empty key `""` holds a value was refused as `: is a value, not a table`; now it names `'.x'`.
"""
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=DEFAULT_EXAMPLES, help="inputs per surface")
    parser.add_argument("--surface", action="append", choices=[s.name for s in SURFACES], help="only these")
    parser.add_argument("--seed", type=int, default=0, help="hypothesis seed (a run replays with it)")
    parser.add_argument("--hang-s", type=float, default=60.0, help="an input running this long is a hang")
    parser.add_argument("--slow-s", type=float, default=10.0, help="an input slower than this is a failure")
    parser.add_argument(
        "--jobs", type=int, default=1, help="worker processes (each surface in as many chunks)"
    )
    parser.add_argument("--chunks", type=int, default=1, help="split each surface (at least --jobs)")
    parser.add_argument("--no-doc", action="store_true", help=f"do not write {DOC.relative_to(REPO_ROOT)}")
    args = parser.parse_args(argv)
    names = [s.name for s in SURFACES if args.surface is None or s.name in args.surface]
    start = time.monotonic()
    tallies = run_all(names, args)
    wall_s = time.monotonic() - start
    print(f"wall time {wall_s:.0f} s with {args.jobs} worker(s)")
    print(table(tallies))
    if not args.no_doc:
        command = "benchmarks/fuzz.py " + " ".join(argv if argv is not None else sys.argv[1:])
        write_doc(DOC, tallies, command.strip(), os.getloadavg(), wall_s)
        print(f"wrote {DOC.relative_to(REPO_ROOT)}")
    return 1 if any(t.failures for t in tallies) else 0


if __name__ == "__main__":
    sys.exit(main())
