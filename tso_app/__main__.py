"""``python -m tso_app`` is the ``tso-app`` command."""

import sys

from tso_app.cli import main

if __name__ == "__main__":
    sys.exit(main())
