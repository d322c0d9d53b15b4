"""``python -m needlesteer.cli``: the ``needlesteer`` command."""

import sys

from needlesteer.cli import main

if __name__ == "__main__":
    sys.exit(main())
