"""`python -m missiond.config [docs/configuration.md]`: print the configuration reference, or write it."""

import sys
from pathlib import Path

from missiond.config.reference import configuration_markdown, write_reference

if len(sys.argv) > 1:
    write_reference(Path(sys.argv[1]))
else:
    print(configuration_markdown(), end="")
