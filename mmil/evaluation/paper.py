"""The paper's published success rates (%), 15 trials per environment, in one place.

Keys: experiment -> row label -> task -> variant -> success rate in percent. Row labels are the
ones :mod:`mmil.experiment` uses for its own runs, so a generated table can sit beside these.
"""

from __future__ import annotations

PICK = "pick_bottle_from_shelf"
PLACE = "place_banana_on_plate"

#: Column headers in the paper's layout.
VARIANT_TITLES: dict[str, str] = {
    "id": "ID",
    "ood_distractor": "OOD (distractor)",
    "ood_shelf": "OOD (shelf)",
    "ood_floor": "OOD (floor)",
    "ood_light": "OOD (light)",
    "ood_colour": "OOD (colour)",
}

#: Row headers in the paper's layout.
ROW_TITLES: dict[str, str] = {
    "original": "Original",
    "vib_h+aug": "VIB(z_h) + Aug",
    "vib_f+aug": "VIB(z_f) + Aug",
    "vib_hf+aug": "VIB(z_h) + VIB(z_f) + Aug",
    "am+aug": "AM + Aug (proposal)",
    "am": "AM",
    "aug": "Aug",
    "in_hand": "o_h, o_p",
    "head": "o_f, o_p",
    "both": "o_h, o_f, o_p (proposal)",
    # Beyond the paper (the masking experiment): backgrounds masked at test time.
    "am+aug-masked": "AM + Aug, masked at test (tracked masks)",
    "am+mask": "AM + Mask (masked in training and test, tracked masks)",
    "am+mask-gt": "AM + Mask, simulator masks at test",
    "am+mask-rigid": "AM + Mask, rigid-part tracker at test (flow:rigid)",
}

PAPER_RESULTS: dict[str, dict[str, dict[str, dict[str, float]]]] = {
    "overall": {
        "original": {
            PICK: {"id": 86.7, "ood_distractor": 46.7, "ood_shelf": 0.0},
            PLACE: {"id": 100.0, "ood_floor": 73.3},
        },
        "vib_h+aug": {
            PICK: {"id": 0.0, "ood_distractor": 6.7, "ood_shelf": 6.7},
            PLACE: {"id": 60.0, "ood_floor": 33.3},
        },
        "vib_f+aug": {
            PICK: {"id": 93.3, "ood_distractor": 73.3, "ood_shelf": 86.7},
            PLACE: {"id": 66.7, "ood_floor": 20.0},
        },
        "vib_hf+aug": {
            PICK: {"id": 86.7, "ood_distractor": 40.0, "ood_shelf": 60.0},
            PLACE: {"id": 13.3, "ood_floor": 0.0},
        },
        "am+aug": {
            PICK: {"id": 93.3, "ood_distractor": 80.0, "ood_shelf": 100.0},
            PLACE: {"id": 93.3, "ood_floor": 86.7},
        },
    },
    "viewpoints": {
        "in_hand": {
            PICK: {"id": 100.0, "ood_distractor": 80.0, "ood_shelf": 80.0},
            PLACE: {"id": 26.7, "ood_floor": 26.7},
        },
        "head": {
            PICK: {"id": 20.0, "ood_distractor": 6.7, "ood_shelf": 6.7},
            PLACE: {"id": 86.7, "ood_floor": 66.7},
        },
        "both": {
            PICK: {"id": 93.3, "ood_distractor": 80.0, "ood_shelf": 100.0},
            PLACE: {"id": 93.3, "ood_floor": 86.7},
        },
    },
    # The paper ran the region ablation on the pick task only.
    "regions": {
        "am": {PICK: {"id": 100.0, "ood_distractor": 73.3, "ood_shelf": 0.0}},
        "aug": {PICK: {"id": 86.7, "ood_distractor": 66.7, "ood_shelf": 66.7}},
        "am+aug": {PICK: {"id": 93.3, "ood_distractor": 80.0, "ood_shelf": 100.0}},
    },
}

#: Place-banana-on-plate success (%) stratified by initial robot-plate distance (< 0.7 m, >= 0.7 m),
#: pooled over its environments, from the viewpoint ablation.
PAPER_DISTANCE_STRATA: dict[str, tuple[float, float]] = {
    "in_hand": (44.4, 19.0),
    "head": (88.9, 71.4),
    "both": (100.0, 85.7),
}


def paper_rate(experiment: str, row: str, task: str, variant: str) -> float | None:
    """The paper's success rate (%) for one cell, or ``None`` where the paper has no number."""
    return PAPER_RESULTS.get(experiment, {}).get(row, {}).get(task, {}).get(variant)
