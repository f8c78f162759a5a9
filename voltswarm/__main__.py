"""`python -m voltswarm ...` is the `voltswarm` command; the launcher starts every component this way.

Imports: voltswarm.commands.
"""

import sys

from voltswarm.commands.cli import main

sys.exit(main())
