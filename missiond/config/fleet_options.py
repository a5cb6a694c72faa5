"""The `[fleet]` table: which boats map together, what they share, and how far apart they keep.

Declared in the config package because the daemon, the planner and the bench all read it, and the config
sits below the daemon (tests/test_layering.py). The planner's part (`separation_m`, how routes are
counted) copies the fields of `missiond.planning.fleet.CoordinationOptions`, so each is declared once,
beside the code that uses it; `coordination()` gives the planner its options.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any, Literal

from missiond.options import InvalidOptionError, Options, option
from missiond.planning.fleet import CoordinationOptions

SHARED = ("samples", "routes")
"""What boats may share: accepted samples (one map) and planned routes (boats spread out)."""


def _coordination(name: str) -> Any:
    """Field `name` of `CoordinationOptions` again, with its default, range and doc."""
    source = next(f for f in dataclasses.fields(CoordinationOptions) if f.name == name)
    meta = source.metadata
    default = (
        source.default_factory() if source.default_factory is not dataclasses.MISSING else source.default
    )
    return option(default, meta["min"], meta["max"], open_low=meta["min_exclusive"], doc=meta["doc"])


@dataclass(frozen=True)
class FleetOptions(Options):
    """Several boats mapping one area: each hears the boats under `<key_prefix>/*/` and nothing else.

    With `share = []` (the default) a boat maps alone, as before fleets. `"samples"` learns every
    boat's accepted samples into one map, `"routes"` plans around the other boats' routes (their
    samples to come, and `separation_m`). A boat whose liveliness token has been gone for
    `peer_timeout_s` mission seconds is dropped from the plan; its samples stay in the map.
    """

    key_prefix: str = option(
        "", doc="the fleet's key prefix, <prefix>/<vehicle_id>/... (empty: zenoh.key_prefix)"
    )
    share: list[Literal["samples", "routes"]] = option(
        [], doc='what the boats share: "samples" (one map), "routes" (plans that spread them); [] alone'
    )
    peer_timeout_s: float = option(
        10.0, 0.0, 3600.0, open_low=True, doc="mission seconds a boat without liveliness stays in the plan"
    )
    history_chunk: int = option(
        500, 1, 10_000, doc="samples in one reply of a boat's sample history (a catch-up asks again for more)"
    )
    catchup_timeout_s: float = option(
        5.0, 0.1, 600.0, doc="wall seconds one sample-history query waits for its reply"
    )
    catchup_retry_s: float = option(
        2.0, 0.0, 3600.0, doc="wall seconds before a failed catch-up from a boat is tried again"
    )
    catchup_period_s: float = option(
        10.0, 0.0, 3600.0, doc="wall seconds between asks of every boat alive for samples missed (0: never)"
    )
    max_peers: int = option(
        16, 1, 1000, doc="other boats whose samples are taken at most (the rest are refused: a flood of ids)"
    )
    samples_queue_size: int = option(
        1024, 1, 1_000_000, doc="peer samples waiting for the loop at most (past it dropped, then caught up)"
    )
    separation_m: float = _coordination("separation_m")
    route_spacing_m: float = _coordination("route_spacing_m")
    count_goal: bool = _coordination("count_goal")
    prior_lengthscale_m: float = _coordination("prior_lengthscale_m")
    outside_region_variance: float = _coordination("outside_region_variance")
    region_anchor_m: list[float] = _coordination("region_anchor_m")  # noqa: RUF009 (a default_factory field)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.key_prefix and not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", self.key_prefix):
            raise InvalidOptionError("key_prefix", f"{self.key_prefix!r} must be 1-64 of [A-Za-z0-9_-]")
        unknown = [item for item in self.share if item not in SHARED]
        if unknown:
            raise InvalidOptionError("share", f"{unknown} are not among {list(SHARED)}")

    def prefix(self, zenoh_prefix: str) -> str:
        """The key prefix the fleet's boats publish under."""
        return self.key_prefix or zenoh_prefix

    @property
    def shares_samples(self) -> bool:
        """True when every boat's samples go into one map."""
        return "samples" in self.share

    @property
    def shares_routes(self) -> bool:
        """True when the boats plan around each other's routes."""
        return "routes" in self.share

    def coordination(self) -> CoordinationOptions:
        """The planner's options for planning among the other boats."""
        return CoordinationOptions(
            separation_m=self.separation_m,
            route_spacing_m=self.route_spacing_m,
            count_goal=self.count_goal,
            prior_lengthscale_m=self.prior_lengthscale_m,
            outside_region_variance=self.outside_region_variance,
            region_anchor_m=list(self.region_anchor_m),
        )
