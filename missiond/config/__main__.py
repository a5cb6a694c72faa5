"""`python -m missiond.config [README.md]`: print the configuration reference, or update the README's."""

import sys
from pathlib import Path

from missiond.config.reference import reference_markdown, update_readme

if len(sys.argv) > 1:
    update_readme(Path(sys.argv[1]))
else:
    print(reference_markdown(), end="")
