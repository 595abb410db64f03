"""``python -m tawe_cli ...``: the same as the ``tawe`` script."""

from tawe_cli.main import main

raise SystemExit(main())
