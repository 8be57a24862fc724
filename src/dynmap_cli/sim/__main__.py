"""``python -m dynmap_cli.sim FOLDER``: rewrite the bundled sample logs."""

from __future__ import annotations

import sys

from dynmap_cli.sim import write_samples


def _main() -> None:
    folder = sys.argv[1] if len(sys.argv) > 1 else "sample_bags"
    for path in write_samples(folder):
        print(path)


if __name__ == "__main__":
    _main()
