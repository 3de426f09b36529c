"""mason tables: the README's tables of topics, actions and publish rights and docs/architecture.md's
diagrams, made from shared/nodes.py, shared/topics.py and shared/security.py and written between
their `<!-- table:NAME -->` markers; a test checks that both files carry them as made.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence

from shared import nodes, security, topics
from shared.config import ROOT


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
    for t in topics.ALL + topics.WALL + topics.ROS + topics.MOBILE:
        rate = f"{t.rate_hz:g} Hz" if t.rate_hz else "event"
        lines.append(_row(f"`/{t.key}`", f"`{t.type_name}`", _who(t, "pub"), _who(t, "sub"), rate, t.qos.describe(),
                          t.doc))
    return "\n".join(lines)


def action_table() -> str:
    lines = [_row("action", "type", "served by", "used by", "what"), _row(*["---"] * 5)]
    for n in nodes.NODES:
        for a in n.actions:
            users = [u.name for u in nodes.NODES if a in u.action_clients] + (
                ["tools"] if a in nodes.TOOLS_CALL else [])
            lines.append(_row(f"`/{a.key}`", f"`{a.type.name}`", n.name,
                              ", ".join(users + ["any ROS 2 action client"]), a.doc))
    return "\n".join(lines)


def publish_table() -> str:
    lines = [_row("identity", "may put on", "may call"), _row("---", "---", "---")]
    for identity, allowed in security.PUBLISH.items():
        calls = [a for a in nodes.TOOLS_CALL] if identity == security.TOOLS else list(
            nodes.BY_NAME[identity].action_clients if identity in nodes.BY_NAME else ())
        if allowed or calls:
            lines.append(_row(f"`{identity}`", ", ".join(f"`/{t.key}`" for t in allowed),
                              ", ".join(f"`/{a.key}`" for a in calls) or "-"))
    nobody = ", ".join(f"`{i}`" for i, a in security.PUBLISH.items() if not a)
    lines.append(_row(nobody + ", any other name the CA signed", "nothing", "nothing"))
    return "\n".join(lines)


# --- docs/architecture.md's diagrams (Mermaid, which GitHub renders) ----------------------------

TOOLS_NODE = "tools"   # the operator's tools on the bus, one identity in secure mode (shared/security.py)


def _label(*lines: str) -> str:
    return '"' + "<br/>".join(x.replace('"', "'") for x in lines) + '"'


def process_diagram() -> str:
    """Services as nodes, each topic an edge from its publisher to each subscriber (one edge per pair,
    its topics listed), actions as thick edges from client to server, the tools and recordings aside."""
    every = topics.ALL + topics.WALL + topics.ROS + topics.MOBILE
    pubs: dict[str, tuple[topics.Topic, ...]] = {n.name: n.publishes for n in nodes.NODES}
    pubs[TOOLS_NODE] = nodes.TOOLS_PUBLISH
    out = ["```mermaid", "flowchart TB",
           f"  router([{_label('router', 'discovery; in secure mode every message and the access control')}])"]
    out += [f"  {n.name}[{_label(n.name, n.doc)}]" for n in nodes.NODES]
    out.append(f"  {TOOLS_NODE}{{{{{_label('tools', 'mason goal, estop, wall, demo, view, play')}}}}}")
    for t in every:   # keep the topic order of the table on every edge
        assert any(t in p for p in pubs.values()), f"/{t.key} has no publisher in shared/nodes.py"
    for pub, published in pubs.items():
        for sub in nodes.NODES:
            carried = [f"/{t.key}" for t in every if t in published and t in sub.subscribes]
            if carried and sub.name != pub:
                out.append(f"  {pub} -->|{_label(*carried)}| {sub.name}")
    for n in nodes.NODES:
        for a in n.actions:
            clients = [c.name for c in nodes.NODES if a in c.action_clients] + (
                [TOOLS_NODE] if a in nodes.TOOLS_CALL else [])
            out += [f"  {c} ==>|{_label(f'/{a.key}', 'action')}| {n.name}" for c in clients]
    out += [f"  recorder --> mcap[({_label('recordings/*.mcap')})]",
            f"  mcap --> offline[{_label('mason replay, info, diff, recover, shots, play', 'on the file')}]",
            f"  offline --> rrd[({_label('.rrd for Rerun')})]", "```"]
    return "\n".join(out)


def layer_diagram() -> str:
    """Who imports whom: shared/ at the bottom, the services' pure cores on it, their bus shells on
    those, the tools on everything (an arrow reads "imports")."""
    services = ", ".join(["router"] + [n.name for n in nodes.NODES])
    out = ["```mermaid", "flowchart BT",
           "  core[" + _label("shared/", "messages, topics, nodes, robot, kinematics, scene, config, wall",
                              "bus, rmw, rosidl, actions, security, recording/") + "]",
           "  cores[" + _label("services/*/core.py and the other pure modules",
                               "laws.py, bricklaying.py, energy.py, packets.py ...", "no bus, time passed in") + "]",
           f"  shells[{_label('services/*/__main__.py', f'the bus shells: {services}')}]",
           f"  lib[{_label('tools/lib/', 'launcher, rerun_log, plot, view model, variants ...')}]",
           f"  cmds[{_label('tools/*.py and bench/', 'one command each: mason COMMAND')}]",
           "  cores --> core", "  shells --> cores", "  shells --> core", "  lib --> core",
           "  cmds --> lib", "  cmds --> core",
           f"  cmds -.->|{_label('in process: the wall, the studies')}| shells", "  cmds -.-> cores", "```"]
    return "\n".join(out)


TABLES = {"topics": topic_table, "actions": action_table, "publish": publish_table}   # the README's
DIAGRAMS = {"processes": process_diagram, "layers": layer_diagram}                  # docs/architecture.md's

README = ROOT / "README.md"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
FILES = (README, ARCHITECTURE)   # each carries some of the tables, each between its markers


def fill(text: str) -> str:
    """`text` with every marked table made anew."""
    for name, make in (TABLES | DIAGRAMS).items():
        start, end = f"<!-- table:{name} -->", f"<!-- /table:{name} -->"
        found = re.search(rf"{start}.*?{end}", text, flags=re.DOTALL)
        if found:
            text = f"{text[:found.start()]}{start}\n{make()}\n{end}{text[found.end():]}"
    return text


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    argparse.ArgumentParser(prog="mason tables", description=__doc__).parse_args(argv)
    for path in FILES:
        text = path.read_text()
        names = [n for n in TABLES | DIAGRAMS if f"<!-- table:{n} -->" in text]
        path.write_text(fill(text))
        print(f"{path.relative_to(ROOT)}: {', '.join(names) or 'no tables'} made anew")
    return 0


if __name__ == "__main__":
    sys.exit(main())
