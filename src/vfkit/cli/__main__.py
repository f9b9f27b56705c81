"""``python -m vfkit.cli``: the same command line as ``vfkit``."""

from vfkit.cli import main

raise SystemExit(main())
