"""What authenticating the GP worker's channel costs, against the alternatives (docs/decisions/015).

For a batch and a posterior of the sizes a mission sends, it measures, in wall milliseconds (median of
`--repeat` runs):

- `seal+open`: HMAC-SHA256 sealing on one side and opening (tag check, replay check) on the other;
- `zenoh`: a put on one loopback zenoh session to the callback of another (what the channel is today);
- `pipe`: `multiprocessing.Pipe` `send_bytes` to `recv_bytes` in a spawned process and back, halved
  (the private channel the record weighs against it).

The posterior sizes are real `StreamingSGP.state_bytes()` at m inducing points. The daemon caps m at
`mission.inducing_at_1s` (560) x sqrt(the wall period), so a posterior of m points comes at most once
every (m / 560)^2 wall seconds. Goal (exit 1 if not met): sealing and opening a posterior costs less than
`--max-share` (5 %) of that period.

    .venv/bin/python benchmarks/bench_internal_channel.py [--repeat 20]
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from missiond.bus.sealed import Opener, Sealer, new_secret
from missiond.mission.samples import Batch, Sample
from missiond.mission.worker import encode_batch
from missiond.ports import free_tcp_port

KEY = "missiond/usv1/gp/posterior"
INDUCING_AT_1S = 560


def _batch_payload(n: int) -> bytes:
    rng = np.random.default_rng(n)
    xy = rng.uniform(0.0, 100.0, (n, 2))
    return encode_batch(Batch(1, tuple(Sample(i, 0.0, x, y, 0.5, "t") for i, (x, y) in enumerate(xy))))


def _posterior_payload(m: int) -> bytes:
    from missiond.gp import Hyperparameters, StreamingSGP, StreamingSGPOptions

    rng = np.random.default_rng(m)
    hyper = Hyperparameters(lengthscale_m=(18.0, 25.0), outputscale=0.8, noise_sd=0.1, mean=0.0)
    gp = StreamingSGP(
        StreamingSGPOptions(),
        hyperparameters=hyper,
        learn_hyperparameters=False,
        inducing_points=rng.uniform(0.0, 1000.0, (m, 2)),
    )
    x = rng.uniform(0.0, 1000.0, (max(2 * m, 100), 2))
    gp.update(x, np.sin(x[:, 0] / 50.0))
    return gp.state_bytes()


def _median_ms(run: Callable[[], None], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        began = time.perf_counter()
        run()
        times.append(time.perf_counter() - began)
    return 1e3 * statistics.median(times)


def seal_open_ms(payload: bytes, repeat: int) -> float:
    """Seal on one side, open on the other (each message a fresh seq)."""
    secret = new_secret()
    sealer, opener = Sealer(secret, 1), Opener(secret)

    def once() -> None:
        opener.open(KEY, sealer.seal(KEY, payload))

    return _median_ms(once, repeat)


def zenoh_ms(payload: bytes, repeat: int) -> float:
    """A put on one loopback session to the callback of another."""
    import zenoh

    from missiond.bus import ZenohOptions, zenoh_config

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    arrived = threading.Event()
    with (
        zenoh.open(zenoh_config(ZenohOptions(listen=[endpoint]))) as a,
        zenoh.open(zenoh_config(ZenohOptions(listen=[], connect=[endpoint]))) as b,
    ):

        def on_sample(sample: zenoh.Sample) -> None:
            sample.payload.to_bytes()  # what a subscriber does with it
            arrived.set()

        subscriber: Any = b.declare_subscriber(KEY, on_sample)
        time.sleep(0.5)  # the route is declared (setup only, not a measurement)

        def once() -> None:
            arrived.clear()
            a.put(KEY, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            if not arrived.wait(30.0):
                raise RuntimeError("zenoh: a put never arrived")

        once()
        ms = _median_ms(once, repeat)
        subscriber.undeclare()
    return ms


def _echo(conn: Connection) -> None:
    while (data := conn.recv_bytes()) != b"stop":
        conn.send_bytes(data)


def pipe_ms(payload: bytes, repeat: int) -> float:
    """Half a round trip through a `multiprocessing.Pipe` to a spawned process."""
    ours, theirs = multiprocessing.get_context("spawn").Pipe()
    process = multiprocessing.get_context("spawn").Process(target=_echo, args=(theirs,), daemon=True)
    process.start()
    try:

        def once() -> None:
            ours.send_bytes(payload)
            ours.recv_bytes()

        once()
        return _median_ms(once, repeat) / 2
    finally:
        ours.send_bytes(b"stop")
        process.join(10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--max-share", type=float, default=0.05, help="seal+open over the period, at most")
    args = parser.parse_args()
    cases = [(f"batch n={n}", _batch_payload(n), 0) for n in (50, 500, 5000)]
    cases += [(f"posterior m={m}", _posterior_payload(m), m) for m in (100, 250, 1000, 2000)]
    print(f"{'message':<18}{'bytes':>12}{'seal+open ms':>14}{'zenoh ms':>10}{'pipe ms':>9}{'of period':>11}")
    ok = True
    for name, payload, m in cases:
        sealed_ms = seal_open_ms(payload, args.repeat)
        bus_ms = zenoh_ms(payload, args.repeat)
        private_ms = pipe_ms(payload, args.repeat)
        share = ""
        if m:
            period_ms = 1e3 * (m / INDUCING_AT_1S) ** 2
            ok = ok and sealed_ms < args.max_share * period_ms
            share = f"{sealed_ms / period_ms:.2%}"
        print(f"{name:<18}{len(payload):>12,}{sealed_ms:>14.3f}{bus_ms:>10.3f}{private_ms:>9.3f}{share:>11}")
    print(f"seal+open under {args.max_share:.0%} of the period of every posterior: {'ok' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
