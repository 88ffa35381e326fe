"""``python -m mikes`` is the ``mikes`` command."""

from mikes.cli import main

raise SystemExit(main())
