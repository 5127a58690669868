"""The README and docs/ describe the repository as it is: every module in the layout, no dead paths."""

from __future__ import annotations

import re
from pathlib import Path

from irld_ros.node.settings import CONFIG_NAMES, SETTING_NAMES

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
README_LIMIT = 12_000
"""Characters: the README is for users; studies and results live in docs/."""


def section(text: str, title: str) -> str:
    """The body of the markdown section ``## title`` (up to the next ``## ``)."""
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert match, f"README.md has no section '## {title}'"
    return match.group(1)


def layout_modules(text: str) -> set[str]:
    """Module files named by the Layout section's code block.

    Each line is a package, ``irld_ros/`` or a path below it (``core/estimators/``),
    followed by the names of its modules; the line stands for the package's
    ``__init__.py`` too.
    """
    body = section(text, "Layout")
    block = re.search(r"^```\n(.*?)^```", body, re.S | re.M)
    assert block, "README.md's Layout section has no code block"
    named = set()
    for line in block.group(1).splitlines():
        package, *modules = line.split()
        assert package.endswith("/"), f"Layout line {line!r} does not start with a package path"
        prefix = package if package == "irld_ros/" else f"irld_ros/{package}"
        named |= {f"{prefix}__init__.py"} | {f"{prefix}{name}.py" for name in modules}
    return named


def package_modules() -> set[str]:
    """Every module file of the package, relative to the repository."""
    return {p.relative_to(ROOT).as_posix() for p in (ROOT / "irld_ros").rglob("*.py")}


def test_readme_is_short():
    size = len(README.read_text())
    assert size <= README_LIMIT, f"README.md has {size} characters, more than {README_LIMIT}: move detail to docs/"


def test_layout_names_every_module_of_the_package():
    named, present = layout_modules(README.read_text()), package_modules()
    missing, stale = sorted(present - named), sorted(named - present)
    assert not missing, f"README.md's Layout section does not name: {', '.join(missing)}"
    assert not stale, f"README.md's Layout section names modules that do not exist: {', '.join(stale)}"


def test_layout_parser_reads_packages_and_modules():
    text = "## Layout\n\n```\nirld_ros/   cli\nnode/       settings worker\n```\n\n## More\n"
    assert layout_modules(text) == {
        "irld_ros/__init__.py",
        "irld_ros/cli.py",
        "irld_ros/node/__init__.py",
        "irld_ros/node/settings.py",
        "irld_ros/node/worker.py",
    }


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to dashes."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    return {slug(h) for h in re.findall(r"^#+ (.*)$", path.read_text(), re.M)}


LINK = re.compile(r"\]\(([^)\s]+)\)")
PATH = re.compile(r"`((?:irld_ros|test|benchmarks|docs|scripts|config|launch|bags)/[\w./-]*)`")
DOTTED = re.compile(r"`(irld_ros(?:\.\w+)+)")


def dead_references(path: Path) -> list[str]:
    """Links, repository paths and ``irld_ros.`` module names in a markdown file that point nowhere."""
    text, dead = path.read_text(), []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        resolved = (path.parent / file).resolve() if file else path
        if not resolved.exists():
            dead.append(f"link {target}")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            dead.append(f"anchor {target}")
    for ref in PATH.findall(text):
        if "*" not in ref and not (ROOT / ref.rstrip(".")).exists():
            dead.append(f"path {ref}")
    for ref in DOTTED.findall(text):
        parts = ref.split(".")
        for n in range(len(parts), 0, -1):
            base = ROOT.joinpath(*parts[:n])
            module = base.with_suffix(".py") if base.with_suffix(".py").exists() else base / "__init__.py"
            if module.exists():
                rest = parts[n:]
                if len(rest) > 1 or (rest and not re.search(rf"\b{rest[0]}\b", module.read_text())):
                    dead.append(f"name {ref}")
                break
        else:
            dead.append(f"module {ref}")
    return dead


def test_readme_and_docs_point_to_existing_files_and_names():
    dead = {p.relative_to(ROOT).as_posix(): refs for p in [README, *DOCS] if (refs := dead_references(p))}
    assert not dead, f"dead references: {dead}"


def test_no_pointer_outside_the_repository():
    for path in [README, *DOCS]:
        assert "../shared/thesis" not in path.read_text(), f"{path.name} points at the thesis outside the repository"


def test_parameters_set_in_examples_exist():
    known = set(CONFIG_NAMES) | set(SETTING_NAMES)
    for path in [README, *DOCS]:
        for name in re.findall(r"-p ([\w.]+):=", path.read_text()):
            assert name in known or name.startswith("qos_overrides."), f"{path.name}: example sets unknown parameter {name!r}"
    for name in re.findall(r"`(\w+):=", README.read_text() + "".join(p.read_text() for p in DOCS)):
        assert name in known, f"an example sets unknown parameter {name!r}"


def test_the_load_line_is_what_the_load_tests_measured():
    from irld_ros.experiments.results_md import readme_load_line

    assert readme_load_line(ROOT) in (ROOT / "README.md").read_text(), (
        "regenerate: test/ros/test_load_figures.py writes docs/results/load.json"
    )
