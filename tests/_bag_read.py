"""Read a bag back for assertions: topic -> [deserialised messages] in log order."""

from __future__ import annotations

from pathlib import Path


def read_topics(bag: Path) -> dict[str, list]:
    from bags.bagio import open_reader

    out: dict[str, list] = {}
    with open_reader(bag) as r:
        for conn, _, raw in r.messages():
            out.setdefault(conn.topic, []).append(r.deserialize(raw, conn.msgtype))
    return out
