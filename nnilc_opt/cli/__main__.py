"""``python -m nnilc_opt.cli``: the ``nnilc-opt`` command."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
