"""docs/model-file.md lists exactly the keys the parsers accept, table by table.

The page's tables are read as they are written (a ``## `[section]` `` heading, then rows that start
with a backticked key, up to the next ``## `` heading); the parsers' key lists are the constants the parsers themselves check
against, and a probe of every documented ``[design]`` and ``[scenario]`` key through the real parser
makes sure those constants are what the parser uses. A key a parser accepts that the page lacks, or a
key on the page that no parser accepts, fails with its name.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from tsfuzzy.errors import ModelError

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "model-file.md"


def documented() -> dict[str, set[str]]:
    """``{section: {key, ...}}`` as docs/model-file.md lists them."""
    tables: dict[str, set[str]] = {}
    section = None
    for line in PAGE.read_text(encoding="utf-8").splitlines():
        head = re.match(r"^## `(.+)`\s*$", line)
        if head:
            section = head.group(1)
            tables[section] = set()
            continue
        if line.startswith("## "):  # a section of prose (e.g. "The URDF route"): its tables are not keys
            section = None
            continue
        row = re.match(r"^\| `([^`]+)` \|", line)
        if row and section is not None:
            tables[section].add(row.group(1))
    return tables


def accepted() -> dict[str, set[str]]:
    """``{section: {key, ...}}`` as the parsers accept them."""
    from codegen import functions, reference
    from harness import scenario
    from lmi.options import design_keys
    from modelgen import spec, uncertainty

    scenario_keys = set(scenario.KEYS) | set(scenario.FOREIGN_KEYS)
    return {
        "(top level)": set(spec.TOP_LEVEL_KEYS),
        "[robot]": set(spec.ROBOT_KEYS),
        "[[robot.links]]": set(spec.LINK_KEYS),
        "[domain]": set(spec.DOMAIN_KEYS),
        "[design]": design_keys(),
        "[uncertainty]": set(uncertainty.KEYS),
        "[uncertainty.sensing]": set(uncertainty.SENSING_KEYS),
        "[scenario]": scenario_keys,
        "[scenario.sensing]": set(scenario.SENSING_KEYS),
        "[scenario.reference]": set(reference.PATH_DEFAULTS) | set(reference.SINES_DEFAULTS) | {"link_lengths"},
        "[scenario.baselines]": set(functions.BASELINE_DEFAULTS),
        "[scenario.presets.<name>]": scenario_keys - {"presets"},
    }


def test_the_page_has_a_table_for_every_parsed_section():
    assert set(documented()) == set(accepted())


@pytest.mark.parametrize("section", sorted(accepted()))
def test_the_page_lists_exactly_the_keys_the_parser_accepts(section):
    page, parser = documented().get(section, set()), accepted()[section]
    assert not parser - page, f"{section}: accepted by the parser but missing from docs/model-file.md: " \
                              f"{sorted(parser - page)}"
    assert not page - parser, f"{section}: on docs/model-file.md but no parser accepts: {sorted(page - parser)}"


def test_every_documented_design_key_is_known_to_the_parser():
    """The constants are the parser's own: no documented [design] key is an unknown key to it (it may
    be refused for another reason: a key of another method, a missing companion key)."""
    from lmi.options import parse_design

    for key in sorted(k for k in documented()["[design]"] if "." not in k):
        try:
            parse_design({key: object()}, {"dt": 0.001}, 2)
        except ModelError as exc:
            assert "unknown key" not in str(exc), f"[design].{key}: {exc}"


def test_every_documented_scenario_key_is_known_to_the_parser():
    from harness.scenario import parse_scenario, parse_sensing

    for key in sorted(documented()["[scenario]"]):
        try:
            parse_scenario({key: object()}, n=2, params=["m1"])
        except ModelError as exc:
            assert "unknown key" not in str(exc), f"[scenario].{key}: {exc}"
    for key in sorted(documented()["[scenario.sensing]"]):
        try:
            parse_sensing({key: object()}, n=2, dt=0.001)
        except ModelError as exc:
            assert "unknown key" not in str(exc), f"[scenario.sensing].{key}: {exc}"
