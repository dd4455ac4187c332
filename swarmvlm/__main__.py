"""``python -m swarmvlm``: the command line."""

from swarmvlm.cli import main

main()
