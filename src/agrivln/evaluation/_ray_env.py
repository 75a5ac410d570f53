"""``--ray-runtime-env FILE``: the Ray runtime environment of a run's actors, read and checked.

For clusters where agrivln, a dependency or a key is missing: a JSON object with
``working_dir`` (a folder uploaded to the cluster and the actors' working folder), ``pip``
(packages installed for the actors) and ``env_vars`` (their environment), given to every
actor of the run (episode actors, replicas, the cache). Anything else is refused, so a typo
is never a silent no-op.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from agrivln.evaluation._options import EvalSetupError

MAX_RUNTIME_ENV_BYTES = 1024 * 1024
"""The largest ``--ray-runtime-env`` file read."""

_RUNTIME_KEYS = ("working_dir", "pip", "env_vars")
_PIP_KEYS = ("packages", "pip_check", "pip_version", "pip_install_options")
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def read_runtime_env(path: Path) -> dict[str, Any]:
    """The Ray runtime environment of ``--ray-runtime-env FILE``, checked: a JSON object of
    ``working_dir`` (a folder, made absolute, or a URI Ray fetches), ``pip`` (a list of
    requirements, a requirements file, or Ray's ``{"packages": [...]}`` form) and
    ``env_vars`` (names to strings).

    Raises:
        EvalSetupError: one sentence naming the file, the field and the fix.
    """
    from agrivln._bounded import read_bytes_bounded

    where = f"--ray-runtime-env {path}"
    try:
        raw = read_bytes_bounded(path, MAX_RUNTIME_ENV_BYTES, what="--ray-runtime-env file")
        value = json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise EvalSetupError(f"{where}: no such file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EvalSetupError(f"{where}: not JSON ({exc}); write a JSON object") from None
    except OSError as exc:
        raise EvalSetupError(f"{where}: {exc}") from None
    if not isinstance(value, dict):
        raise EvalSetupError(
            f"{where}: must be a JSON object with working_dir, pip or env_vars "
            f"(got {type(value).__name__})"
        )
    unknown = sorted(set(value) - set(_RUNTIME_KEYS))
    if unknown:
        raise EvalSetupError(
            f"{where}: unknown field(s) {', '.join(unknown)}; agrivln passes "
            f"{', '.join(_RUNTIME_KEYS)} to Ray"
        )
    env: dict[str, Any] = {}
    if "working_dir" in value:
        env["working_dir"] = _working_dir(where, value["working_dir"])
    if "pip" in value:
        env["pip"] = _pip(where, value["pip"])
    if "env_vars" in value:
        env["env_vars"] = _env_vars(where, value["env_vars"])
    return env


def _working_dir(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise EvalSetupError(f"{where}: working_dir must be a folder path or a URI (a string)")
    if "://" in value:
        return value
    folder = Path(value).expanduser().resolve()
    if not folder.is_dir():
        raise EvalSetupError(f"{where}: working_dir {value}: no such folder here ({folder})")
    return str(folder)


def _pip(where: str, value: Any) -> Any:
    def packages(items: Any, name: str) -> list[str]:
        if not isinstance(items, list) or not all(isinstance(i, str) and i for i in items):
            raise EvalSetupError(
                f'{where}: {name} must be a list of requirements (strings such as "agrivln[ray]")'
            )
        return list(items)

    if isinstance(value, str):
        file = Path(value).expanduser().resolve()
        if not file.is_file():
            raise EvalSetupError(f"{where}: pip {value}: no such requirements file ({file})")
        return str(file)
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(_PIP_KEYS))
        if unknown or "packages" not in value:
            raise EvalSetupError(
                f"{where}: pip as an object needs packages (a list) and may have "
                f"{', '.join(_PIP_KEYS[1:])}" + (f"; unknown: {', '.join(unknown)}" * bool(unknown))
            )
        return {**value, "packages": packages(value["packages"], "pip.packages")}
    return packages(value, "pip")


def _env_vars(where: str, value: Any) -> dict[str, str]:
    if not isinstance(value, dict):
        raise EvalSetupError(f"{where}: env_vars must be an object of names to strings")
    for name, text in value.items():
        if not _ENV_NAME.match(name):
            raise EvalSetupError(f"{where}: env_vars: {name!r} is not a variable name")
        if not isinstance(text, str) or "\0" in text:
            raise EvalSetupError(
                f"{where}: env_vars.{name} must be a string (got {json.dumps(text)[:40]})"
            )
    return dict(value)


__all__ = ["MAX_RUNTIME_ENV_BYTES", "read_runtime_env"]
