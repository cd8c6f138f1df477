"""`python scripts/theorem1.py ARGS` is `pgsd theorem1 ARGS`
(pgsd_jax/cli/theorem1.py); the old name stays for scripts/docs_figures.py's job list."""

import sys

from pgsd_jax import cli

if __name__ == "__main__":
    sys.exit(cli.main(["theorem1", *sys.argv[1:]], configure=True))
