import sys

from pyclog.tradeoff import main

sys.exit(main())
