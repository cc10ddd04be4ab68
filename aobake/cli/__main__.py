"""`python -m aobake.cli ...`, as the `aobake` script."""

from . import main

main()
