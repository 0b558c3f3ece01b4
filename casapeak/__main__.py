import sys

from casapeak.cli import main

sys.exit(main())
