import sys

from phenomvs.cli import main

sys.exit(main())
