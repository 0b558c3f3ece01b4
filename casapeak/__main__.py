import sys

from casapeak.cli import main

__all__: list[str] = []

sys.exit(main())
