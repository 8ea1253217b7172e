#!/usr/bin/env python3
"""The Dockerfile against what deploy/k8s's manifests expect of the image, statically.

    python deploy/docker/check.py              # the repository's Dockerfile and manifests
    python deploy/docker/check.py --self-test  # broken Dockerfiles, in memory, must fail

Nothing is built or run: CI has no Docker daemon. The check parses the Dockerfile
(dockerfile-parse 2.0.1), .dockerignore and deploy/k8s/*.yaml (PyYAML, which
kubernetes-validate brings) and fails, naming the file and what is missing, when:

- a manifest's image is not the tag that the docs' `docker build -t` builds;
- the final stage does not put `aegis` into a directory on its PATH, built by
  `cargo build --release --locked` in a stage that copied the repository's Cargo.toml;
- a path under /opt/aegis that a manifest's command names is not provided by a COPY of a
  file that exists in the repository;
- the final stage's base is not a Debian release (which has /bin/bash);
- AEGIS_WORKER_PYTHON is not the python of the venv that scripts/setup-python.sh creates,
  that script or a file it reads is missing from the image, or no RUN installs the
  aegis_reflex wheel into that venv;
- a COPY source from the build context is missing, or excluded by .dockerignore, or a file
  that git tracks under it is excluded.

What a base image sets is not known without pulling it; a base image is taken to have
Debian's default PATH. Heredocs and `COPY --parents` are refused: the parser does not read
the one, and the other copies differently.
"""

from __future__ import annotations

import argparse
import io
import json
import posixpath
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# The PATH of a Debian image (python:* puts /usr/local/bin first, which is already on it).
DEBIAN_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
DEBIAN_RELEASES = ("bullseye", "bookworm", "trixie", "forky")
# Shells that every Debian release has (usrmerge: /bin is /usr/bin).
DEBIAN_SHELLS = ("/bin/bash", "/bin/sh", "/usr/bin/bash", "/usr/bin/env")
INSTRUCTIONS = {
    "ADD",
    "ARG",
    "CMD",
    "COPY",
    "ENTRYPOINT",
    "ENV",
    "EXPOSE",
    "FROM",
    "HEALTHCHECK",
    "LABEL",
    "MAINTAINER",
    "ONBUILD",
    "RUN",
    "SHELL",
    "STOPSIGNAL",
    "USER",
    "VOLUME",
    "WORKDIR",
}
SETUP_SCRIPT = "scripts/setup-python.sh"


class CheckError(Exception):
    """A problem that stops the check from reading its inputs."""


@dataclass
class Inputs:
    """What the check reads; the self-test replaces some of it with broken text."""

    root: Path
    dockerfile: str
    dockerignore: str
    manifests: dict[str, str]  # name relative to root -> text
    docs: dict[str, str]  # name relative to root -> text
    tracked: list[str] | None  # git's tracked files, None when git cannot list them

    @classmethod
    def load(cls, root: Path) -> Inputs:
        dockerfile = root / "Dockerfile"
        if not dockerfile.is_file():
            raise CheckError(f"{dockerfile}: no Dockerfile at the repository root")
        ignore = root / ".dockerignore"
        manifests = {
            str(p.relative_to(root)): p.read_text(encoding="utf-8")
            for p in sorted((root / "deploy" / "k8s").glob("*.yaml"))
        }
        if not manifests:
            raise CheckError("deploy/k8s: no *.yaml manifests")
        docs = {
            str(p.relative_to(root)): p.read_text(encoding="utf-8")
            for p in [root / "README.md", *sorted((root / "docs").rglob("*.md"))]
            if p.is_file()
        }
        return cls(
            root=root,
            dockerfile=dockerfile.read_text(encoding="utf-8"),
            dockerignore=ignore.read_text(encoding="utf-8") if ignore.is_file() else "",
            manifests=manifests,
            docs=docs,
            tracked=git_tracked(root),
        )


def git_tracked(root: Path) -> list[str] | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "ls-files", "-z"],
            capture_output=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    return [name for name in out.decode("utf-8", "replace").split("\0") if name]


# --- .dockerignore --------------------------------------------------------------------


@dataclass
class IgnorePattern:
    text: str
    negated: bool
    regex: re.Pattern[str]


def pattern_regex(pattern: str) -> re.Pattern[str]:
    """A .dockerignore pattern as Docker's pattern matcher reads it: `*` and `?` within one
    path element, `**` across any number of them."""
    out = []
    i = 0
    while i < len(pattern):
        c = pattern[i]
        if c == "*":
            if pattern.startswith("**", i):
                i += 2
                if pattern.startswith("/", i):
                    i += 1
                    out.append("(?:.*/)?")
                else:
                    out.append(".*")
                continue
            out.append("[^/]*")
        elif c == "?":
            out.append("[^/]")
        elif c == "[":
            end = pattern.find("]", i + 1)
            if end < 0:
                out.append(re.escape(c))
            else:
                body = pattern[i + 1 : end]
                if body.startswith("^"):
                    body = "!" + body[1:]
                out.append(
                    "[" + ("^" + body[1:] if body.startswith("!") else body) + "]"
                )
                i = end
        elif c == "\\" and i + 1 < len(pattern):
            i += 1
            out.append(re.escape(pattern[i]))
        else:
            out.append(re.escape(c))
        i += 1
    return re.compile("".join(out) + r"\Z")


def read_dockerignore(text: str) -> list[IgnorePattern]:
    patterns = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        negated = line.startswith("!")
        body = line[1:].strip() if negated else line
        body = posixpath.normpath(body).lstrip("/")
        if body in ("", "."):
            continue
        patterns.append(IgnorePattern(line, negated, pattern_regex(body)))
    return patterns


def excluded_by(patterns: list[IgnorePattern], rel: str) -> str | None:
    """The pattern that leaves `rel` (relative to the context) out, or None. As in Docker, a
    pattern that matches a parent directory matches its files, and the last match wins."""
    rel = posixpath.normpath(rel)
    if rel == ".":
        return None
    parts = rel.split("/")
    prefixes = ["/".join(parts[: n + 1]) for n in range(len(parts))]
    verdict: str | None = None
    for pattern in patterns:
        if any(pattern.regex.match(p) for p in prefixes):
            verdict = None if pattern.negated else pattern.text
    return verdict


# --- the Dockerfile -------------------------------------------------------------------


# A COPY source as the check sees it: (concrete path, whether it is a directory or None).
Sources = Callable[[str], list[tuple[str, bool | None]]]


@dataclass
class Copy:
    line: int
    from_stage: str | None  # None: the build context
    sources: list[str]
    dest: str  # absolute; a trailing "/" kept

    def candidates(self, path: str, expand: Sources) -> list[str]:
        """The source paths that `path` in the image would come from through this COPY."""
        concrete = [entry for src in self.sources for entry in expand(src)]
        dest = self.dest.rstrip("/") or "/"
        into_dir = self.dest.endswith("/") or len(concrete) > 1
        out = []
        for src, is_dir in concrete:
            # A directory's contents go into dest.
            if is_dir is not False:
                rest = under(path, dest)
                if rest is not None:
                    out.append(
                        posixpath.normpath(posixpath.join(src, rest)) if rest else src
                    )
            # A file goes to dest/<its name>, or to dest itself.
            if is_dir is not True:
                name = posixpath.basename(src.rstrip("/"))
                if path == (posixpath.join(dest, name) if into_dir else dest):
                    out.append(src)
        return out


def under(path: str, directory: str) -> str | None:
    """`path` relative to `directory` ("" for the directory itself), or None."""
    directory = directory.rstrip("/") or "/"
    if path == directory:
        return ""
    prefix = directory if directory.endswith("/") else directory + "/"
    return path[len(prefix) :] if path.startswith(prefix) else None


@dataclass
class Run:
    line: int
    command: str
    workdir: str
    env: dict[str, str]


@dataclass
class Stage:
    index: int
    line: int
    base: str
    name: str | None
    parent: Stage | None
    args: dict[str, str] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    workdir: str = "/"
    copies: list[Copy] = field(default_factory=list)
    runs: list[Run] = field(default_factory=list)
    env_lines: dict[str, int] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"stage {self.name or self.index} ({self.base})"

    def root_image(self) -> tuple[str, int]:
        stage = self
        while stage.parent is not None:
            stage = stage.parent
        return stage.base, stage.line


def parse_dockerfile(text: str) -> list[Stage]:
    from dockerfile_parse import DockerfileParser
    from dockerfile_parse.util import WordSplitter, extract_key_values

    parser = DockerfileParser(fileobj=io.StringIO(text))
    global_args: dict[str, str] = {}
    stages: list[Stage] = []
    for item in parser.structure:
        instruction = item["instruction"].upper()
        value: str = item["value"]
        line = item["startline"] + 1
        if instruction == "COMMENT":
            continue
        if instruction not in INSTRUCTIONS:
            raise CheckError(
                f"Dockerfile:{line}: {instruction} is not an instruction; a heredoc? "
                "dockerfile-parse does not read heredocs, write the RUN without one"
            )
        if instruction == "ARG" and not stages:
            global_args.update(extract_key_values(True, global_args, {}, value))
            continue
        if instruction == "FROM":
            words = [w for w in WordSplitter(value, args=global_args).split() if w]
            words = [w for w in words if not w.startswith("--")]
            if not words:
                raise CheckError(f"Dockerfile:{line}: FROM without an image")
            base = words[0]
            name = words[2] if len(words) >= 3 and words[1].lower() == "as" else None
            parent = next(
                (s for s in stages if s.name and s.name == base.lower()), None
            )
            stage = Stage(
                len(stages), line, base, name.lower() if name else None, parent
            )
            if parent is not None:
                stage.env = dict(parent.env)
                stage.workdir = parent.workdir
            else:
                stage.env = {"PATH": DEBIAN_PATH}
            stages.append(stage)
            continue
        if not stages:
            raise CheckError(f"Dockerfile:{line}: {instruction} before the first FROM")
        stage = stages[-1]
        if instruction == "ARG":
            for key, val in extract_key_values(True, stage.args, stage.env, value):
                stage.args[key] = global_args.get(key, "") if val == "" else val
        elif instruction == "ENV":
            for key, val in extract_key_values(True, stage.args, stage.env, value):
                stage.env[key] = val
                stage.env_lines[key] = line
        elif instruction == "WORKDIR":
            words = WordSplitter(value, args=stage.args, envs=stage.env).split()
            stage.workdir = posixpath.normpath(
                posixpath.join(stage.workdir, " ".join(words))
            )
        elif instruction == "RUN":
            stage.runs.append(Run(line, value, stage.workdir, dict(stage.env)))
        elif instruction in ("COPY", "ADD"):
            stage.copies.append(
                parse_copy(instruction, value, line, stage, WordSplitter)
            )
    if not stages:
        raise CheckError("Dockerfile: no FROM")
    return stages


def parse_copy(
    instruction: str, value: str, line: int, stage: Stage, splitter: type
) -> Copy:
    flags: dict[str, str] = {}
    rest = value.strip()
    while rest.startswith("--"):
        word, _, rest = rest.partition(" ")
        key, _, val = word[2:].partition("=")
        flags[key] = val
        rest = rest.strip()
    if "parents" in flags:
        raise CheckError(
            f"Dockerfile:{line}: {instruction} --parents is not checked here"
        )
    if rest.startswith("["):
        try:
            words = [str(w) for w in json.loads(rest)]
        except json.JSONDecodeError as e:
            raise CheckError(
                f"Dockerfile:{line}: {instruction}'s JSON form: {e}"
            ) from e
    else:
        words = list(splitter(rest, args=stage.args, envs=stage.env).split())
    if len(words) < 2:
        raise CheckError(
            f"Dockerfile:{line}: {instruction} needs a source and a destination"
        )
    *sources, dest = words
    if not dest.startswith("/"):
        trailing = "/" if dest.endswith("/") else ""
        dest = posixpath.normpath(posixpath.join(stage.workdir, dest)) + trailing
    from_stage = flags.get("from")
    return Copy(line, from_stage.lower() if from_stage else None, sources, dest)


# --- the check ------------------------------------------------------------------------


@dataclass
class Found:
    """Where an image path comes from: a repository path, or why not."""

    repo_path: str | None
    via: list[str]
    problem: str | None = None


def shell_vars(command: str) -> str:
    """`command` with the values of its own plain assignments (`venv=/x; "$venv/bin"`) put in."""
    for name, value in re.findall(
        r"(?:^|[\s;&|(])([A-Za-z_]\w*)=([^\s;&|)\"'$]+)", command
    ):
        command = re.sub(rf"\$\{{{name}\}}|\${name}\b", value, command)
    return command


class Checker:
    def __init__(self, inputs: Inputs) -> None:
        self.inputs = inputs
        self.root = inputs.root
        self.ignore = read_dockerignore(inputs.dockerignore)
        self.errors: list[str] = []
        self.checked: list[str] = []
        self.stages: list[Stage] = []

    def error(self, message: str) -> None:
        self.errors.append(message)

    def ok(self, message: str) -> None:
        self.checked.append(message)

    def kind(self, rel: str) -> bool | None:
        """Whether `rel` in the repository is a directory; None where it does not exist."""
        path = self.root / rel
        return True if path.is_dir() else False if path.is_file() else None

    def expand_context(self, src: str) -> list[tuple[str, bool | None]]:
        """A COPY source from the build context: its matches in the repository (a missing
        source stays, as itself, so that the check can say it is missing)."""
        rel = posixpath.normpath(src.lstrip("/"))
        if any(c in rel for c in "*?["):
            matches = sorted(str(p.relative_to(self.root)) for p in self.root.glob(rel))
            if matches:
                return [(m, self.kind(m)) for m in matches]
        return [(rel, self.kind(rel))]

    @staticmethod
    def expand_stage(src: str) -> list[tuple[str, bool | None]]:
        return [(posixpath.normpath(src), None)]

    def stage_named(self, name: str) -> Stage | None:
        return next(
            (s for s in self.stages if s.name == name or str(s.index) == name), None
        )

    def resolve(self, stage: Stage, path: str, before: int | None = None) -> Found:
        """Where `path` in `stage` comes from through COPYs (those before line `before`)."""
        problems: list[str] = []
        for copy in reversed(stage.copies):
            if before is not None and copy.line >= before:
                continue
            where = f"Dockerfile:{copy.line}"
            if copy.from_stage is None:
                for rel in copy.candidates(path, self.expand_context):
                    if self.kind(rel) is None:
                        problems.append(
                            f"{where} copies it from {rel}, which the repository lacks"
                        )
                        continue
                    pattern = excluded_by(self.ignore, rel)
                    if pattern is not None:
                        problems.append(
                            f"{where} copies it from {rel}, which .dockerignore excludes "
                            f"(pattern {pattern})"
                        )
                        continue
                    return Found(rel, [where])
                continue
            source = self.stage_named(copy.from_stage)
            if source is None:
                continue
            for src in copy.candidates(path, self.expand_stage):
                inner = self.resolve(source, src)
                if inner.repo_path is not None:
                    return Found(inner.repo_path, [where, *inner.via])
                if inner.problem:
                    problems.append(inner.problem)
        if not problems and stage.parent is not None:
            return self.resolve(stage.parent, path)
        return Found(None, [], "; ".join(problems) or None)

    def run(self) -> None:
        try:
            self.stages = parse_dockerfile(self.inputs.dockerfile)
        except CheckError as e:
            self.error(str(e))
            return
        final = self.stages[-1]
        self.ok(f"Dockerfile: {len(self.stages)} stages, the final one {final.label}")
        self.check_context_copies()
        self.check_base(final)
        self.check_aegis_on_path(final)
        self.check_worker_python(final)
        manifests = self.read_manifests()
        self.check_image_tag(manifests)
        self.check_manifest_commands(final, manifests)

    # --- the Dockerfile on its own ----------------------------------------------------

    def check_context_copies(self) -> None:
        """COPY sources from the build context exist and .dockerignore keeps them."""
        tracked = self.inputs.tracked
        count = 0
        for stage in self.stages:
            for copy in stage.copies:
                where = f"Dockerfile:{copy.line}"
                if copy.from_stage is not None:
                    if self.stage_named(copy.from_stage) is None:
                        self.error(
                            f"{where}: COPY --from={copy.from_stage} names no earlier stage "
                            "(it would pull an image, which this check cannot see into)"
                        )
                    continue
                for src in copy.sources:
                    count += 1
                    for rel, is_dir in self.expand_context(src):
                        if is_dir is None:
                            self.error(
                                f"{where}: COPY source {src} is not in the repository"
                            )
                            continue
                        pattern = excluded_by(self.ignore, rel)
                        if pattern is not None:
                            self.error(
                                f"{where}: COPY source {rel} is excluded by .dockerignore "
                                f"(pattern {pattern})"
                            )
                            continue
                        if not is_dir or tracked is None:
                            continue
                        prefix = "" if rel == "." else rel + "/"
                        for name in tracked:
                            if not name.startswith(prefix):
                                continue
                            pattern = excluded_by(self.ignore, name)
                            if pattern is not None:
                                self.error(
                                    f"{where}: COPY {src} leaves out {name}, which git tracks: "
                                    f".dockerignore excludes it (pattern {pattern})"
                                )
        if tracked is None:
            how = "(git cannot list its files here, so not checked file by file)"
        else:
            how = "and .dockerignore leaves out no file that git tracks under them"
        self.ok(
            f"the {count} COPY sources from the build context are in the repository, {how}"
        )

    def check_base(self, final: Stage) -> None:
        base, line = final.root_image()
        image, _, tag = base.split("@", 1)[0].split("/")[-1].partition(":")
        release = next(
            (r for r in DEBIAN_RELEASES if r in re.split(r"[-_.]", tag)), None
        )
        if release is None and image == "debian" and tag[:1].isdigit():
            release = f"Debian {tag}"
        if release is None:
            self.error(
                f"Dockerfile:{line}: the final stage's base {base} names no Debian release "
                f"({', '.join(DEBIAN_RELEASES)}) in its tag; the manifests run /bin/bash, "
                "which a Debian base has (e.g. python:3.12-slim-bookworm)"
            )
            return
        self.ok(
            f"the final stage's base {base} is Debian ({release}), which has /bin/bash"
        )

    def check_aegis_on_path(self, final: Stage) -> None:
        path_dirs = [d for d in final.env.get("PATH", "").split(":") if d]
        for directory in path_dirs:
            target = posixpath.join(directory, "aegis")
            found = self.binary_copy(final, target)
            if found is not None:
                self.check_cargo_build(*found, target)
                return
        self.error(
            f"Dockerfile: the final stage, {final.label}, puts no aegis into a directory on "
            f"its PATH ({':'.join(path_dirs)}); the manifests run `aegis`"
        )

    def binary_copy(self, stage: Stage, target: str) -> tuple[Copy, str] | None:
        """The last COPY that puts `target` into `stage`, with its source."""
        current: Stage | None = stage
        while current is not None:
            for copy in reversed(current.copies):
                expand = (
                    self.expand_context
                    if copy.from_stage is None
                    else self.expand_stage
                )
                srcs = copy.candidates(target, expand)
                if copy.from_stage is None:
                    srcs = [s for s in srcs if self.kind(s) is False]
                if srcs:
                    return copy, srcs[0]
            current = current.parent
        return None

    def check_cargo_build(self, copy: Copy, src: str, target: str) -> None:
        where = f"Dockerfile:{copy.line}"
        builder = self.stage_named(copy.from_stage) if copy.from_stage else None
        if builder is None:
            self.error(
                f"{where}: {target} comes from {src}, not from a cargo build in the Dockerfile"
            )
            return
        for run in builder.runs:
            if not re.search(r"\bcargo\s+build\b", run.command):
                continue
            target_dir = run.env.get("CARGO_TARGET_DIR") or "target"
            target_dir = posixpath.normpath(posixpath.join(run.workdir, target_dir))
            if src != posixpath.join(target_dir, "release", "aegis"):
                continue
            words = run.command.split()
            lacking = [flag for flag in ("--release", "--locked") if flag not in words]
            if lacking:
                self.error(
                    f"Dockerfile:{run.line}: the cargo build of {src} lacks {lacking[0]}"
                )
                return
            manifest = self.resolve(
                builder, posixpath.join(run.workdir, "Cargo.toml"), before=run.line
            )
            if manifest.repo_path != "Cargo.toml":
                self.error(
                    f"Dockerfile:{run.line}: cargo build runs in {run.workdir}, where no earlier "
                    "COPY put the repository's Cargo.toml"
                )
                return
            self.ok(
                f"aegis is at {target}, on the final stage's PATH, from `cargo build --release "
                f"--locked` in {builder.label} (Dockerfile:{run.line})"
            )
            return
        self.error(
            f"{where}: {target} is copied from {src} in {builder.label}, which no "
            "`cargo build --release --locked` there writes"
        )

    def check_worker_python(self, final: Stage) -> None:
        runs: list[tuple[Stage, Run]] = []
        current: Stage | None = final
        while current is not None:
            runs = [(current, r) for r in current.runs] + runs
            current = current.parent
        setup = next(((s, r) for s, r in runs if "setup-python.sh" in r.command), None)
        if setup is None:
            self.error(
                f"Dockerfile: no RUN of the final stage runs {SETUP_SCRIPT}, which creates the "
                "workers' venv"
            )
            return
        stage, run = setup
        match = re.search(r"([^\s;&|'\"]*setup-python\.sh)", shell_vars(run.command))
        assert match is not None
        script = posixpath.normpath(posixpath.join(run.workdir, match.group(1)))
        found = self.resolve(stage, script, before=run.line)
        if found.repo_path != SETUP_SCRIPT:
            why = f" ({found.problem})" if found.problem else ""
            self.error(
                f"Dockerfile:{run.line}: it runs {script}, which no earlier COPY provides from "
                f"the repository's {SETUP_SCRIPT}{why}"
            )
            return
        text = (self.root / SETUP_SCRIPT).read_text(encoding="utf-8")
        if 'root="$(cd "$(dirname "$0")/.." && pwd)"' not in text or (
            'venv="$root/.venv"' not in text
        ):
            self.error(
                f"{SETUP_SCRIPT}: it no longer makes its venv at .venv beside scripts/; "
                "deploy/docker/check.py needs to learn where it does"
            )
            return
        image_root = posixpath.dirname(posixpath.dirname(script))
        venv = posixpath.join(image_root, ".venv")
        # What the setup scripts read from the repository ($root/...) must be there too.
        needed = {SETUP_SCRIPT}
        for name in (SETUP_SCRIPT, "scripts/setup-libero.sh"):
            if (self.root / name).is_file():
                body = (self.root / name).read_text(encoding="utf-8")
                needed.update(re.findall(r"\$root/([\w./-]*[\w-])", body))
        needed = {n for n in needed if n.split("/")[0] != ".venv"}
        missing = []
        for name in sorted(needed):
            image_path = posixpath.join(image_root, name)
            got = self.resolve(stage, image_path, before=run.line)
            if got.repo_path != name:
                missing.append(
                    image_path + (f" ({got.problem})" if got.problem else "")
                )
        if missing:
            self.error(
                f"Dockerfile:{run.line}: {SETUP_SCRIPT} reads what no earlier COPY provides: "
                + ", ".join(missing)
            )
        want = posixpath.join(venv, "bin", "python")
        got_python = final.env.get("AEGIS_WORKER_PYTHON")
        if got_python != want:
            line = final.env_lines.get("AEGIS_WORKER_PYTHON")
            self.error(
                f"Dockerfile{f':{line}' if line else ''}: AEGIS_WORKER_PYTHON is {got_python!r} "
                f"in the final stage, not {want}, the python of the venv that {SETUP_SCRIPT} "
                f"creates (Dockerfile:{run.line})"
            )
            return
        wheel = next(
            (
                r
                for _, r in runs
                if r.line >= run.line
                and "aegis_reflex" in r.command
                and venv + "/bin/" in shell_vars(r.command)
            ),
            None,
        )
        if wheel is None:
            self.error(
                f"Dockerfile: no RUN from line {run.line} on installs the aegis_reflex wheel "
                f"into {venv}; the workers are `python -m aegis_reflex.worker`"
            )
            return
        self.ok(
            f"AEGIS_WORKER_PYTHON={want} is the venv {SETUP_SCRIPT} creates "
            f"(Dockerfile:{run.line}), with the aegis_reflex wheel (Dockerfile:{wheel.line}); "
            f"what it and setup-libero.sh read is copied before it: {', '.join(sorted(needed))}"
        )

    # --- the manifests ----------------------------------------------------------------

    def read_manifests(self) -> dict[str, list[dict]]:
        try:
            import yaml
        except ImportError:
            raise CheckError(
                "PyYAML is missing (kubernetes-validate brings it; or pip install pyyaml)"
            ) from None
        out: dict[str, list[dict]] = {}
        for name, text in self.inputs.manifests.items():
            try:
                containers = [
                    c for doc in yaml.safe_load_all(text) for c in find_containers(doc)
                ]
            except yaml.YAMLError as e:
                self.error(f"{name}: not YAML: {e}")
                continue
            if not containers:
                self.error(f"{name}: no containers")
            out[name] = containers
        return out

    def check_image_tag(self, manifests: dict[str, list[dict]]) -> None:
        built: dict[str, str] = {}
        for name, text in self.inputs.docs.items():
            for m in re.finditer(
                r"docker build\b[^\n`]*?\s(?:-t|--tag)[ =]([^\s`]+)", text
            ):
                built.setdefault(m.group(1), name)
        if not built:
            self.error(
                "README.md, docs/: no `docker build -t TAG` says which image to build"
            )
            return
        images = 0
        for name, containers in manifests.items():
            for c in containers:
                images += 1
                image = c.get("image")
                if image not in built:
                    self.error(
                        f"{name}: container {c.get('name')}'s image is {image!r}, not the tag "
                        f"the docs build ({', '.join(sorted(built))})"
                    )
        tags = ", ".join(f"{tag} ({doc})" for tag, doc in sorted(built.items()))
        self.ok(
            f"the {images} containers of deploy/k8s run the tag the docs build: {tags}"
        )

    def check_manifest_commands(
        self, final: Stage, manifests: dict[str, list[dict]]
    ) -> None:
        named = 0
        for name, containers in manifests.items():
            for c in containers:
                words = [
                    str(w) for w in (c.get("command") or []) + (c.get("args") or [])
                ]
                program = words[0] if words else ""
                outside = program.startswith("/") and not program.startswith(
                    "/opt/aegis/"
                )
                if outside and program not in DEBIAN_SHELLS:
                    self.error(
                        f"{name}: container {c.get('name')} runs {program}, which this "
                        "check does not know a Debian base to have"
                    )
                for path in sorted(
                    set(re.findall(r"/opt/aegis(?:/[\w.+-]+)*", "\n".join(words)))
                ):
                    named += 1
                    found = self.resolve(final, path)
                    if found.repo_path is None:
                        why = found.problem or "no COPY in the final stage provides it"
                        self.error(f"{name}: its command names {path}: {why}")
                        continue
                    self.ok(
                        f"{name}: {path} is the repository's {found.repo_path} "
                        f"(COPY at {', '.join(found.via)}, not excluded)"
                    )
        if named == 0:
            self.ok("the manifests' commands name no path under /opt/aegis")


def find_containers(node: object) -> list[dict]:
    out: list[dict] = []
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("containers", "initContainers") and isinstance(value, list):
                out.extend(c for c in value if isinstance(c, dict))
            else:
                out.extend(find_containers(value))
    elif isinstance(node, list):
        for value in node:
            out.extend(find_containers(value))
    return out


def check(inputs: Inputs) -> Checker:
    checker = Checker(inputs)
    try:
        checker.run()
    except CheckError as e:
        checker.error(str(e))
    return checker


# --- the self-test --------------------------------------------------------------------


def swap(text: str, old: str, new: str) -> str:
    if old not in text:
        raise AssertionError(
            f"the self-test's mutation no longer applies: {old!r} is not there"
        )
    return text.replace(old, new, 1)


def self_test(inputs: Inputs) -> int:
    good = check(inputs)
    if good.errors:
        print("self-test: the repository's own Dockerfile fails:", file=sys.stderr)
        for e in good.errors:
            print(f"  {e}", file=sys.stderr)
        return 1
    d = inputs.dockerfile
    phase = "deploy/k8s/phase-job.yaml"
    cases: list[tuple[str, Callable[[], Inputs], str]] = [
        (
            "an Alpine final stage",
            lambda: replace(
                inputs,
                dockerfile=swap(
                    d, "FROM python:3.12-slim-bookworm", "FROM python:3.12-alpine"
                ),
            ),
            "names no Debian release",
        ),
        (
            "aegis off PATH",
            lambda: replace(
                inputs,
                dockerfile=swap(d, "/usr/local/bin/aegis", "/opt/aegis/bin/aegis"),
            ),
            "puts no aegis into a directory on its PATH",
        ),
        (
            "aegis built without --locked",
            lambda: replace(
                inputs,
                dockerfile=swap(d, "--release --locked --bin", "--release --bin"),
            ),
            "lacks --locked",
        ),
        (
            "no COPY of deploy/",
            lambda: replace(
                inputs, dockerfile=swap(d, "COPY deploy/ /opt/aegis/deploy/\n", "")
            ),
            "names /opt/aegis/deploy/prepare-shard.sh: no COPY in the final stage provides it",
        ),
        (
            "a COPY of a path the repository lacks",
            lambda: replace(
                inputs, dockerfile=swap(d, "COPY deploy/ ", "COPY deploy-x/ ")
            ),
            "COPY source deploy-x/ is not in the repository",
        ),
        (
            "deploy/ excluded by .dockerignore",
            lambda: replace(
                inputs, dockerignore=inputs.dockerignore + "\ndeploy/*.sh\n"
            ),
            "which .dockerignore excludes (pattern deploy/*.sh)",
        ),
        (
            "scripts/ excluded by .dockerignore",
            lambda: replace(inputs, dockerignore=inputs.dockerignore + "\nscripts\n"),
            "COPY source scripts is excluded by .dockerignore (pattern scripts)",
        ),
        (
            "no COPY of scripts/",
            lambda: replace(
                inputs, dockerfile=swap(d, "COPY scripts/ /opt/aegis/scripts/\n", "")
            ),
            "runs /opt/aegis/scripts/setup-python.sh, which no earlier COPY provides",
        ),
        (
            "AEGIS_WORKER_PYTHON elsewhere",
            lambda: replace(
                inputs,
                dockerfile=swap(
                    d,
                    "AEGIS_WORKER_PYTHON=/opt/aegis/.venv/bin/python",
                    "AEGIS_WORKER_PYTHON=/usr/local/bin/python3",
                ),
            ),
            "AEGIS_WORKER_PYTHON is '/usr/local/bin/python3' in the final stage",
        ),
        (
            "a heredoc",
            lambda: replace(
                inputs,
                dockerfile=swap(d, "WORKDIR /data\n", "RUN <<EOF\necho hi\nEOF\n"),
            ),
            "dockerfile-parse does not read heredocs",
        ),
        (
            "a manifest with another image",
            lambda: replace(
                inputs,
                manifests={
                    **inputs.manifests,
                    phase: swap(
                        inputs.manifests[phase],
                        "image: ghcr.io/aegis-robotics/aegis:latest",
                        "image: ghcr.io/aegis-robotics/aegis:dev",
                    ),
                },
            ),
            f"{phase}: container aegis's image is 'ghcr.io/aegis-robotics/aegis:dev'",
        ),
    ]
    failed = 0
    for what, make, expected in cases:
        try:
            broken = check(make())
        except AssertionError as e:
            print(f"self-test FAILED: {what}: {e}", file=sys.stderr)
            failed += 1
            continue
        if not any(expected in e for e in broken.errors):
            failed += 1
            print(
                f"self-test FAILED: {what}: expected an error with {expected!r}",
                file=sys.stderr,
            )
            for e in broken.errors or ["(no error at all)"]:
                print(f"  got: {e}", file=sys.stderr)
            continue
        first = next(e for e in broken.errors if expected in e)
        print(f"self-test ok: {what} fails: {first}")
    if failed:
        return 1
    print(
        f"self-test: the repository's Dockerfile passes and {len(cases)} broken ones fail"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--self-test", action="store_true", help="check that broken inputs fail"
    )
    parser.add_argument(
        "--root", type=Path, default=ROOT, help="the repository (default: this one)"
    )
    args = parser.parse_args(argv)
    try:
        import dockerfile_parse  # noqa: F401
    except ImportError:
        print(
            "check.py needs dockerfile-parse: pip install dockerfile-parse==2.0.1",
            file=sys.stderr,
        )
        return 2
    try:
        inputs = Inputs.load(args.root.resolve())
    except CheckError as e:
        print(f"FAIL: {e}", file=sys.stderr)
        return 1
    if args.self_test:
        return self_test(inputs)
    result = check(inputs)
    if result.errors:
        for e in result.errors:
            print(f"FAIL: {e}", file=sys.stderr)
        print(
            f"the Dockerfile does not give deploy/k8s what it expects ({len(result.errors)} "
            "problems)",
            file=sys.stderr,
        )
        return 1
    for line in result.checked:
        print(f"ok: {line}")
    print(
        "the Dockerfile gives deploy/k8s what it expects (checked statically; nothing built)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
