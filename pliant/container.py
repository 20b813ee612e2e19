"""Container entry point: read secrets from files, then run the ``pliant`` CLI.

``PLIANT_TOKEN_FILE`` / ``PLIANT_VIEWER_TOKEN_FILE`` name files (docker or compose secrets) whose
content becomes ``PLIANT_TOKEN`` / ``PLIANT_VIEWER_TOKEN``: the token never sits in the image, the
compose file or the process arguments.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence


def load_secret_files(env: dict[str, str]) -> dict[str, str]:
    out = dict(env)
    for name in ("PLIANT_TOKEN", "PLIANT_VIEWER_TOKEN"):
        path = env.get(f"{name}_FILE")
        if not path:
            continue
        try:
            value = open(path, encoding="utf-8").read().strip()  # noqa: SIM115
        except OSError as exc:
            raise SystemExit(f"error: cannot read {name}_FILE {path}: {exc.strerror}") from None
        if not value:
            raise SystemExit(f"error: {name}_FILE {path} is empty")
        out[name] = value
    return out


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.update(load_secret_files(dict(os.environ)))
    from pliant.cli import main as cli_main

    return cli_main(list(argv) if argv is not None else sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
