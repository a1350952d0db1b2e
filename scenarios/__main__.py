"""``python -m scenarios`` is the same as the ``regassist`` command."""

from scenarios.cli import main

raise SystemExit(main())
