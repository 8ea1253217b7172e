"""Every Hugging Face file a run configuration's LeRobot policies load, fetched or checked.

A LeRobot worker runs with ``HF_HUB_OFFLINE=1``: it reads the local Hugging Face cache
and never downloads. A policy needs more than its own repository. SmolVLA builds its VLM
backbone from ``vlm_model_name`` (its ``config.json`` and processor files), a saved
pre-processor may name a tokenizer repository (π0.5's is ``google/paligemma-3b-pt-224``,
which is gated), and a local checkpoint directory must exist. A missing file would fail
only when the worker loads the policy, after the simulator has started.

    python -m aegis_reflex.hub check --config examples/libero/paper.toml
    python -m aegis_reflex.hub fetch --config examples/libero/paper.toml

``check`` reads only the cache and prints one line per file with ``ok`` or ``MISSING``
(``--json``: one JSON document); it exits 1 when anything is missing. ``fetch`` downloads
what is missing (it needs the hub, and a token for a gated repository: ``hf auth login``)
and then checks. A policy repository is fetched whole (its weights included); a VLM or
tokenizer repository only for its configuration and tokenizer files (``*.json``,
``*.model``, ``*.txt``, ``*.jinja``), since the policy's own weights hold the VLM's.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# A VLM or tokenizer repository: what AutoConfig, AutoProcessor and AutoTokenizer read.
TOKENIZER_PATTERNS = ["*.json", "*.model", "*.txt", "*.jinja"]
# One of each group must be present for a tokenizer or a VLM backbone to load.
TOKENIZER_FILES = [["tokenizer.json", "tokenizer.model"], ["tokenizer_config.json"]]
VLM_FILES = [
    ["config.json"],
    *TOKENIZER_FILES,
    ["processor_config.json", "preprocessor_config.json"],
]
POLICY_FILES = [["config.json"], ["model.safetensors", "model.safetensors.index.json"]]
ROLES = ("weak", "strong", "second_strong")


@dataclass
class Need:
    """One source a role needs: a local directory or a hub repository, and its files."""

    role: str
    what: str  # "policy", "VLM backbone (vlm_model_name)", "tokenizer (…)"
    source: str  # a directory or a repo id
    files: list[list[str]]  # one of each group
    patterns: list[str] | None = None  # None: the whole repository
    found: dict[str, str | None] = field(default_factory=dict)  # group label -> path

    @property
    def missing(self) -> list[str]:
        return [label for label, path in self.found.items() if path is None]


def _is_local(source: str) -> bool:
    return source.startswith(("/", "./", "../", "~")) or Path(source).expanduser().is_dir()


def _cached(repo: str, filename: str) -> str | None:
    from huggingface_hub import try_to_load_from_cache

    hit = try_to_load_from_cache(repo_id=repo, filename=filename)
    return hit if isinstance(hit, str) else None


def _locate(need: Need) -> None:
    """Fills ``need.found``: for each group of files, the path of the first one present."""
    for group in need.files:
        label = " or ".join(group)
        path = None
        for name in group:
            if _is_local(need.source):
                candidate = Path(need.source).expanduser() / name
                path = str(candidate) if candidate.is_file() else None
            else:
                path = _cached(need.source, name)
            if path is not None:
                break
        need.found[label] = path


def _policy_dir(need: Need) -> Path | None:
    config = need.found.get("config.json")
    return Path(config).parent if config else None


def _dependencies(role: str, policy_dir: Path) -> list[Need]:
    """What the policy in ``policy_dir`` loads from elsewhere: SmolVLA's VLM backbone, a
    tokenizer its saved pre-processor names, π0/π0.5's tokenizer when it has none saved."""
    out: list[Need] = []
    config = json.loads((policy_dir / "config.json").read_text())
    kind = str(config.get("type", ""))
    if kind == "smolvla" and config.get("vlm_model_name"):
        out.append(
            Need(
                role,
                "VLM backbone (vlm_model_name)",
                str(config["vlm_model_name"]),
                VLM_FILES,
                TOKENIZER_PATTERNS,
            )
        )
    pre = policy_dir / "policy_preprocessor.json"
    names: list[str] = []
    if pre.is_file():
        for step in json.loads(pre.read_text()).get("steps", []):
            name = (step.get("config") or {}).get("tokenizer_name")
            # A tokenizer saved beside the policy (lerobot >= 0.5) is a relative directory.
            if isinstance(name, str) and not (policy_dir / name).is_dir():
                names.append(name)
    elif kind in ("pi0", "pi05", "pi0_fast") and config.get("text_tokenizer_name"):
        names.append(str(config["text_tokenizer_name"]))
    for name in names:
        if any(n.source == name for n in out):
            continue
        out.append(
            Need(
                role,
                "tokenizer (policy_preprocessor.json)",
                name,
                TOKENIZER_FILES,
                TOKENIZER_PATTERNS,
            )
        )
    return out


def needs(config_path: Path) -> list[Need]:
    """Every source the configuration's LeRobot roles need, located in the cache or on
    disk. A policy whose own files are missing has its dependencies listed once it is
    there (they are read from its ``config.json``)."""
    try:
        import tomllib  # Python >= 3.11; the LeRobot workers need 3.12
    except ImportError as e:
        raise SystemExit(
            "python -m aegis_reflex.hub needs Python >= 3.11 (tomllib), as the workers do"
        ) from e
    try:
        doc = tomllib.loads(config_path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SystemExit(f"{config_path}: {e}") from e
    out: list[Need] = []
    policies = doc.get("policies", {})
    for role in ROLES:
        spec = policies.get(role)
        if not isinstance(spec, dict) or spec.get("backend") != "lerobot":
            continue
        path = spec.get("path")
        if not isinstance(path, str):
            raise SystemExit(f"{config_path}: policies.{role}.path is missing")
        files = [["config.json"]] if spec.get("random_weights") else POLICY_FILES
        policy = Need(role, "policy", path, files)
        _locate(policy)
        out.append(policy)
        where = _policy_dir(policy)
        if where is not None:
            for dep in _dependencies(role, where):
                _locate(dep)
                out.append(dep)
    return out


def _fetch(need: Need) -> str | None:
    """Downloads a missing hub source; returns an error message, or None."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import GatedRepoError, RepositoryNotFoundError

    if _is_local(need.source):
        return (
            f"{need.source} is a local directory and cannot be fetched: build or copy it "
            "there (docs/libero.md, 'The second strong policy')"
        )
    try:
        snapshot_download(repo_id=need.source, allow_patterns=need.patterns)
    except GatedRepoError:
        return (
            f"{need.source} is gated: accept its licence at https://huggingface.co/"
            f"{need.source} and log in (`hf auth login`), then fetch again"
        )
    except RepositoryNotFoundError:
        return (
            f"{need.source}: neither a local directory nor a repository on the hub (or it "
            "is private)"
        )
    except Exception as e:  # the hub raises many kinds; all are reported as they are
        return f"{need.source}: {type(e).__name__}: {e}"
    return None


def report(all_needs: list[Need], as_json: bool) -> int:
    missing = [n for n in all_needs if n.missing]
    if as_json:
        print(
            json.dumps(
                {
                    "ok": not missing,
                    "sources": [
                        {"role": n.role, "what": n.what, "source": n.source, "files": n.found}
                        for n in all_needs
                    ],
                },
                indent=2,
            )
        )
    else:
        for n in all_needs:
            for label, path in n.found.items():
                state = "ok     " if path else "MISSING"
                print(f"{state} {n.role:<13} {n.what}: {n.source}: {label}")
        if missing:
            print(
                f"\n{sum(len(n.missing) for n in missing)} file(s) missing; on a machine with "
                "hub access run `python -m aegis_reflex.hub fetch --config …` "
                "(scripts/fetch-models.sh)",
                file=sys.stderr,
            )
        elif not all_needs:
            print("no LeRobot policy in this configuration: nothing to fetch", file=sys.stderr)
    return 1 if missing else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m aegis_reflex.hub",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    ap.add_argument("command", choices=["check", "fetch"])
    ap.add_argument("--config", type=Path, required=True, help="the run configuration (TOML)")
    ap.add_argument("--json", action="store_true", help="one JSON document on standard output")
    args = ap.parse_args(argv)
    found = needs(args.config)
    if args.command == "fetch":
        errors = []
        # Two rounds: a policy's dependencies are known once its config.json is here.
        for _ in range(2):
            for n in found:
                if n.missing:
                    message = _fetch(n)
                    if message and message not in errors:
                        errors.append(message)
            found = needs(args.config)
        for message in errors:
            print(f"fetch: {message}", file=sys.stderr)
    return report(found, args.json)


def _run() -> Any:
    sys.exit(main())


if __name__ == "__main__":
    _run()
