"""The page's Constraints folder: one checkbox per constraint the station's scene declares
(docs/constraints.md), each sending the ``constraint`` command and labelled with the tool's
clearance to it while it is on; the boxes show the station's state (a refused switch-on, a
new scene) whenever it changes."""

from __future__ import annotations

from vfkit.station.page_text import clearance_text


def panel_constraints(p) -> None:
    """The folder, in the controlling client's panel ``p`` (page_panel._Panel); none when
    the scene declares no constraint."""
    c = p.s.get("constraints")
    if not c:
        return
    active = set(c.get("active", ()))
    boxes = {}
    with p.gui.add_folder("Constraints", expand_by_default=True):
        p.gui.add_markdown(EXPLAINED)
        for name in c.get("clearance_mm", {}):
            box = p.gui.add_checkbox(
                box_label(name, c), name in active, hint=f"on: the tool stays out of {name}"
            )
            box.on_update(_switch(p, name, box))
            boxes[name] = box
        p.near["constraint"] = p.gui.add_markdown("")
    p.state.update(constraint_boxes=boxes, constraint_shown=frozenset(active))


#: The folder's first line: what a ticked box does, and what it does not.
EXPLAINED = (
    "Ticked: a hard limit whatever the fixture — a region the tool never enters (red in the "
    "view; grey while off), a port its shaft stays through (amber), a cone or joint range it "
    "stays within. Beside each: the tool's clearance (mm; negative: inside) or room to spare, "
    "and its push, felt while you move into it. It stays on through an e-stop and any mode "
    "change until you untick it. It cannot be ticked with the tool (tip or shaft) inside it; "
    "inside its margin it only stops the tool going deeper."
)


def box_label(name: str, c: dict) -> str:
    """A box's label: the constraint's name and, while it is on, the tool's clearance to it
    (mm, or degrees for an angle) and its push where it pushes (plain text, not markdown)."""
    if name not in c.get("active", ()):
        return name
    shown = clearance_text(name, c)
    if shown is None:
        return name
    text = f"{name} · {shown}"
    f = (c.get("force_n") or {}).get(name) or 0.0
    return text + (f" · {f:.1f} N" if f >= 0.05 else "")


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
    for name, box in boxes.items():  # the clearances beside the boxes (sent when they change)
        label = box_label(name, c)
        if box.label != label:
            box.label = label
    active = frozenset(c.get("active", ()))
    new_refusal = s.get("refused_total") != state.get("constraint_refused_seen")
    state["constraint_refused_seen"] = s.get("refused_total")
    if state.get("constraint_shown") == active and not new_refusal:
        return
    state["constraint_shown"] = active
    for name, box in boxes.items():
        if box.value != (name in active):
            box.value = name in active
