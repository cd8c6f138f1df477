"""`python scripts/s_robustness.py ARGS` is `pgsd s-robustness ARGS`
(pgsd_jax/cli/s_robustness.py); the old name stays for scripts/docs_figures.py's job list."""

import sys

from pgsd_jax import cli

if __name__ == "__main__":
    sys.exit(cli.main(["s-robustness", *sys.argv[1:]], configure=True))
