"""Reading a user's TOML file (rig, sensor, randomisation) with one-line errors: the one reader all of them use."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from starnav.errors import ConfigError


def read_toml(path: Path, where: str) -> dict[str, Any]:
    """The table of a TOML file; ConfigError starting with ``where`` when it is missing, not a file, not UTF-8 text or not TOML."""
    try:
        if path.exists() and not path.is_file():
            raise ConfigError(f"{where}: not a file")
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{where}: not a TOML text file (byte {exc.start} is not UTF-8)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
