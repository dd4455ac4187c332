"""``python -m swarmvlm.cli``: the command line, as the stack's launcher starts its processes."""

from swarmvlm.cli import main

main()
