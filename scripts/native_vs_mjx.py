"""`python scripts/native_vs_mjx.py ARGS` is `pgsd native-vs-mjx ARGS`
(pgsd_jax/cli/native_vs_mjx.py); the old name stays for scripts/docs_figures.py's job list."""

import sys

from pgsd_jax import cli

if __name__ == "__main__":
    sys.exit(cli.main(["native-vs-mjx", *sys.argv[1:]], configure=True))
