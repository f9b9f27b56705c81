"""The NASA-TLX questionnaire the station's page asks after each block of a live study
(:class:`vfkit.study.live.LiveStudy`): its scales, their names, and the check of one answer."""

from __future__ import annotations

__all__ = ["TLX_LABELS", "TLX_SCALES", "tlx_scores"]

#: The NASA-TLX's six scales (Hart & Staveland 1988), each rated 0-100 in steps of 5; a
#: block's raw TLX is their mean (Hart 2006).
TLX_SCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
#: The scales as the questionnaire names them.
TLX_LABELS = {
    "mental": "Mental demand",
    "physical": "Physical demand",
    "temporal": "Temporal demand",
    "performance": "Performance",
    "effort": "Effort",
    "frustration": "Frustration",
}


def tlx_scores(scores: object) -> dict[str, int]:
    """A questionnaire's six ratings, checked: each of :data:`TLX_SCALES` an integer 0-100
    in steps of 5 (ValueError names what is wrong and what is accepted)."""
    if not isinstance(scores, dict) or set(scores) != set(TLX_SCALES):
        got = sorted(scores) if isinstance(scores, dict) else type(scores).__name__
        raise ValueError(f"the NASA-TLX needs the six ratings {', '.join(TLX_SCALES)}; got {got}")
    out = {}
    for k in TLX_SCALES:
        v = scores[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
            raise ValueError(f"NASA-TLX {k}: a number 0-100 in steps of 5, got {v!r}")
        if not (0 <= v <= 100 and float(v) % 5 == 0):
            raise ValueError(f"NASA-TLX {k}: a number 0-100 in steps of 5, got {v!r}")
        out[k] = int(v)
    return out
