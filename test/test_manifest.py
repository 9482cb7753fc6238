"""package.xml names only rosdep keys that exist, and covers every pinned requirement.

``rosdep install --from-paths src --ignore-src`` stops at the first unknown key, so one wrong
key makes the package uninstallable the usual ROS way. The known keys are kept, with the
rosdistro commit they were read from, in test/data/rosdep_keys.yaml.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
KEYS = yaml.safe_load((ROOT / "test/data/rosdep_keys.yaml").read_text())
DEPEND_TAGS = ("depend", "exec_depend", "build_depend", "build_export_depend", "test_depend")


def _manifest_keys() -> dict[str, str]:
    root = ElementTree.parse(ROOT / "package.xml").getroot()
    return {element.text.strip(): element.tag for tag in DEPEND_TAGS
            for element in root.iter(tag)}


def _requirements(name: str) -> list[str]:
    names = []
    for line in (ROOT / name).read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line and not line.startswith("-"):
            names.append(re.split(r"[\[=<>~! ]", line, maxsplit=1)[0].lower())
    return names


def test_every_key_in_package_xml_is_a_known_rosdep_key():
    known = set(KEYS["python_keys"]) | set(KEYS["ros_packages"])
    unknown = sorted(set(_manifest_keys()) - known)
    assert not unknown, f"package.xml names keys rosdep does not know: {unknown}"
    assert re.fullmatch(r"[0-9a-f]{40}", KEYS["rosdistro_commit"])


def test_every_requirement_has_a_key_in_package_xml_or_a_reason():
    declared = _manifest_keys()
    pip_for_key = {**KEYS["python_keys"], **KEYS["ros_packages"]}
    covered = {pip_for_key[key] for key in declared}
    runtime = set(_requirements("requirements.txt"))
    for name in runtime | set(_requirements("requirements-dev.txt")):
        if name in covered:
            continue
        reason = KEYS["no_key"].get(name)
        assert reason, f"{name} is pinned but has neither a key in package.xml nor a reason"
    # runtime dependencies are exec dependencies, test-only ones test dependencies
    for key, tag in declared.items():
        pip_name = pip_for_key[key]
        if tag == "test_depend":
            assert pip_name not in runtime, f"{key} is a runtime dependency, not test only"
        else:
            assert pip_name in runtime, f"{key} ({tag}) is not in requirements.txt"
