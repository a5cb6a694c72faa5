"""`python -m missiond.config [REFERENCE.md] [--default-toml PATH]`: the generated config files.

The configuration reference and the default mission file, both generated from the options classes
(the reference printed, or each written where given).
"""

import argparse
from pathlib import Path

from missiond.config.default_file import write_default_toml
from missiond.config.reference import configuration_markdown, write_reference

parser = argparse.ArgumentParser(prog="python -m missiond.config")
parser.add_argument(
    "reference", nargs="?", type=Path, help="write the reference here (docs/configuration.md)"
)
parser.add_argument("--default-toml", type=Path, help="write the default mission here (configs/default.toml)")
args = parser.parse_args()
if args.reference is not None:
    write_reference(args.reference)
if args.default_toml is not None:
    write_default_toml(args.default_toml)
if args.reference is None and args.default_toml is None:
    print(configuration_markdown(), end="")
