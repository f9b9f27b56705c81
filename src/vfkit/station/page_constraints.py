"""The page's Constraints folder: one checkbox per constraint the station's scene declares
(docs/constraints.md), each sending the ``constraint`` command; the boxes show the station's
state (a refused switch-on, a new scene) whenever it changes."""

from __future__ import annotations


def panel_constraints(p) -> None:
    """The folder, in the controlling client's panel ``p`` (page_panel._Panel); none when
    the scene declares no constraint."""
    c = p.s.get("constraints")
    if not c:
        return
    active = set(c.get("active", ()))
    boxes = {}
    with p.gui.add_folder("Constraints", expand_by_default=False):
        for name in c.get("clearance_mm", {}):
            box = p.gui.add_checkbox(
                f"{name}", name in active, hint="on: the tool stays out of it (docs/constraints.md)"
            )
            box.on_update(_switch(p, name, box))
            boxes[name] = box
        p.near["constraint"] = p.gui.add_markdown("")
    p.state.update(constraint_boxes=boxes, constraint_shown=frozenset(active))


def _switch(p, name: str, box):
    def send(_e) -> None:
        on = bool(box.value)
        if (name in p.state.get("constraint_shown", frozenset())) == on:
            return  # the box shows the station's state again (follow_constraints): no request
        label = f"constraint {name} {'on' if on else 'off'}"
        p.st.send("constraint", label=label, name=name, on=on)

    return send


def follow_constraints(state: dict, s: dict) -> None:
    """The boxes show which constraints are on whenever the station's set changes (a refused
    switch-on leaves its box unticked again; an e-stop or a scene leaves them as the station
    has them); between changes they keep what the operator ticked."""
    boxes = state.get("constraint_boxes")
    c = s.get("constraints")
    if not boxes or not c:
        return
    active = frozenset(c.get("active", ()))
    new_refusal = s.get("refused_total") != state.get("constraint_refused_seen")
    state["constraint_refused_seen"] = s.get("refused_total")
    if state.get("constraint_shown") == active and not new_refusal:
        return
    state["constraint_shown"] = active
    for name, box in boxes.items():
        if box.value != (name in active):
            box.value = name in active
