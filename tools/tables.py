"""The README's tables of topics, actions and publish rights, made from shared/nodes.py,
shared/topics.py and shared/security.py: `python -m tools.tables` writes them into the README
between their `<!-- table:NAME -->` markers, and a test checks that the README carries them as made.
"""

from __future__ import annotations

import re
import sys

from shared.config import ROOT

from shared import nodes, security, topics


def _row(*cells: str) -> str:
    return "| " + " | ".join(cells) + " |"


def _who(topic: topics.Topic, kind: str) -> str:
    names = [n.name for n in nodes.NODES if topic in (n.publishes if kind == "pub" else n.subscribes)]
    if kind == "pub" and topic in nodes.TOOLS_PUBLISH:
        names.append("tools")
    return ", ".join(names) or "-"


def topic_table() -> str:
    lines = [_row("topic", "type", "published by", "subscribed by", "rate", "QoS", "what"),
             _row(*["---"] * 7)]
    for t in topics.ALL + topics.WALL + topics.ROS:
        rate = f"{t.rate_hz:g} Hz" if t.rate_hz else "event"
        lines.append(_row(f"`/{t.key}`", f"`{t.type_name}`", _who(t, "pub"), _who(t, "sub"), rate, t.qos.describe(),
                          t.doc))
    return "\n".join(lines)


def action_table() -> str:
    lines = [_row("action", "type", "served by", "used by", "what"), _row(*["---"] * 5)]
    for n in nodes.NODES:
        for a in n.actions:
            users = [u.name for u in nodes.NODES if a in u.action_clients] + (["tools"] if a in nodes.TOOLS_CALL else [])
            users = ", ".join(users + ["any ROS 2 action client"])
            lines.append(_row(f"`/{a.key}`", f"`{a.type.name}`", n.name, users, a.doc))
    return "\n".join(lines)


def publish_table() -> str:
    lines = [_row("identity", "may put on", "may call"), _row("---", "---", "---")]
    for identity, allowed in security.PUBLISH.items():
        calls = [a for a in nodes.TOOLS_CALL] if identity == security.TOOLS else list(
            nodes.BY_NAME[identity].action_clients if identity in nodes.BY_NAME else ())
        if allowed or calls:
            lines.append(_row(f"`{identity}`", ", ".join(f"`/{t.key}`" for t in allowed),
                              ", ".join(f"`/{a.key}`" for a in calls) or "-"))
    lines.append(_row(", ".join(f"`{i}`" for i, a in security.PUBLISH.items() if not a) + ", any other name the CA signed",
                      "nothing", "nothing"))
    return "\n".join(lines)


TABLES = {"topics": topic_table, "actions": action_table, "publish": publish_table}


README = ROOT / "README.md"


def fill(text: str) -> str:
    """`text` with every marked table made anew."""
    for name, make in TABLES.items():
        text = re.sub(rf"<!-- table:{name} -->.*?<!-- /table:{name} -->",
                      lambda _m: f"<!-- table:{name} -->\n{make()}\n<!-- /table:{name} -->", text, flags=re.DOTALL)
    return text


def main() -> int:
    text = README.read_text()
    README.write_text(fill(text))
    print(f"{README}: tables {', '.join(TABLES)} made anew")
    return 0


if __name__ == "__main__":
    sys.exit(main())
