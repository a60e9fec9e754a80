"""``python -m usvs.scene``: see `usvs.scene.cli`."""

from usvs.scene.cli import main

raise SystemExit(main())
