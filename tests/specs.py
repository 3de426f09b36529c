"""Wall specs with a few keys changed, for the tests of the spec's checks and of the planners."""

from __future__ import annotations

import tomllib

import tomli_w

from shared.wall import WallSpec, parse_spec


def edited_spec(text: str, changes: dict[str, object], nesting: str) -> WallSpec:
    """`text` parsed with each `section__key=value` of `changes` set; `nesting` splits a section name
    into its tables (`"_"`: feeder_full is [feeder.full]; `"."`: site.x is [site.x])."""
    data = tomllib.loads(text)
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        table = data
        for part in section.split(nesting):
            table = table.setdefault(part, {})
        table[key] = value
    return parse_spec(tomli_w.dumps(data), "test")
