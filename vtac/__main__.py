import sys

from vtac.cli import main

sys.exit(main())
