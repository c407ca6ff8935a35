"""`python -m tools` is the `trajlib` command."""

from tools.cli import main

raise SystemExit(main())
