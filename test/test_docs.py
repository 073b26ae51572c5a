"""The interface reference (docs/reference.md) cannot drift from the code, nor the code from the
graph; the README cites only what the repository holds."""
from __future__ import annotations

import time
from pathlib import Path

from pam_actuator_ros import docs

ROOT = Path(__file__).resolve().parents[1]
IGNORED = {"/rosout", "/parameter_events", "/diagnostics"}


def test_reference_is_the_generated_one():
    text = (ROOT / "docs" / "reference.md").read_text()
    assert docs.replace_section(text, docs.reference_markdown()) == text, \
        "docs/reference.md is stale: run `python -m pam_actuator_ros.docs --write docs/reference.md`"


def test_readme_is_short_and_cites_only_what_the_repository_holds():
    import re
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    for path in set(re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text)):  # relative markdown links
        assert (ROOT / path).exists(), f"README links to {path}, which the repository does not hold"
    for doc in ["README.md", *(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]:
        body = (ROOT / doc).read_text()
        for absent in ("design.md", "platform-notes.md", "paper.md", "the issue's"):
            assert absent not in body, f"{doc} cites {absent!r}, which a reader does not have"


def test_every_parameter_row_has_a_description_and_valid_default():
    for name in docs.NODE_CLASSES:
        for p in docs.node_class(name).PARAMS:
            assert p.description, (name, p.name)
            p.check(p.default)  # the default itself passes validation


def test_topic_table_matches_the_running_graph(tmp_path):
    """Start the whole simulated graph and compare each node's real publishers/subscriptions."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    from pam_actuator_ros.bringup import NodeGraph
    from pam_actuator_ros.nodes.signals import close_ros
    from pam_actuator_ros.paths import config_file

    graph = NodeGraph(config_file("sim.yaml"), namespace="/pam", log_dir=tmp_path)
    rclpy.init()
    node = rclpy.create_node("docs_probe", namespace="/pam")
    ex = EventsExecutor()
    ex.add_node(node)
    try:
        graph.start()
        want = {n for n in docs.NODE_CLASSES}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
            names = {n for n, ns in node.get_node_names_and_namespaces() if ns == "/pam"}
            if want <= names:
                break
        assert want <= names, f"nodes missing: {want - names}"

        def mismatches():
            out = {}
            for name in docs.NODE_CLASSES:
                pubs = {t for t, _ in node.get_publisher_names_and_types_by_node(name, "/pam")} - IGNORED
                subs = {t for t, _ in node.get_subscriber_names_and_types_by_node(name, "/pam")} - IGNORED
                doc_pubs = {f"/pam/{t}" for n, d, t, _, _ in docs.TOPICS if n == name and d == "pub"}
                doc_subs = {f"/pam/{t}" for n, d, t, _, _ in docs.TOPICS if n == name and d == "sub"}
                if pubs != doc_pubs or subs != doc_subs:
                    out[name] = (pubs ^ doc_pubs, subs ^ doc_subs)
            return out
        # discovery of each endpoint takes its time on a loaded machine: wait (bounded) for it
        deadline = time.monotonic() + 20
        while mismatches() and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        assert not mismatches(), f"(publishers, subscriptions) differing from docs.TOPICS: {mismatches()}"
    finally:
        graph.stop()
        close_ros(ex, [node])
