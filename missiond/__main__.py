import sys

from missiond.cli import main

sys.exit(main())
