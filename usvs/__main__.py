"""`python -m usvs` is `python -m usvs.run`."""

from usvs.run import main

main()
