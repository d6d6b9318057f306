import sys

from hfojax.cli import main

sys.exit(main())
