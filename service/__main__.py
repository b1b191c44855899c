"""``python -m service``: the grasp service (see :mod:`service.cli`)."""

from service.cli import main

raise SystemExit(main())
