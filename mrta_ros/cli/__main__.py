"""``python -m mrta_ros.cli``: the ``mrta`` command line."""
import sys

from .main import main

sys.exit(main())
