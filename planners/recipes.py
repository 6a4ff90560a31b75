"""The offline planner's knowledge as data: which words name which task, and which skills do it.

A recipe maps one task onto an ordered list of library skill names. A step may name
alternatives (``"place_sponge|put_back_sponge"``: the first one the library has wins) and may be
optional (a trailing ``?``: skipped when the library has none of its names). When another
developer renames a skill, the change here is one line. The skill lists are checked against the
library at plan time, so a missing skill is reported, never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

COLOURS = ("red", "green", "blue", "yellow", "orange", "purple", "white", "black")
"""Colour words the grammar recognises (pieces, cubes and the like)."""


@dataclass(frozen=True)
class Recipe:
    """One task the offline planner can do: its cue words, its skill steps, its scene objects."""

    name: str
    summary: str
    example: str
    steps: tuple[str, ...]
    cues: dict[str, float]
    """Canonical word -> weight; a clause whose best total reaches ``MIN_SCORE`` names this task."""
    scene_objects: tuple[str, ...] = ()
    """Names of ``planners.scene`` objects that show this task's scene (any one suffices)."""
    per_colour: bool = False
    """Run the (last) step once per colour: named in the instruction, else seen in the scene.

    A step ``name_{k}`` is a numbered series instead (``sort_piece_1``, ``sort_piece_2``, ...):
    all of them run, each only while the task's ``<task>_success`` checker does not hold yet."""


MIN_SCORE = 2.0

RECIPES: tuple[Recipe, ...] = (
    Recipe(
        name="clean_trash",
        summary="clean up the trash: grasp it, carry it to the bin, throw it in, come back",
        example="clean up the trash on the table",
        steps=("grasp_trash", "move_to_bin", "throw_trash", "return_to_start"),
        cues={"trash": 3, "bin": 2, "throw": 2, "dispose": 3, "clean": 1, "tidy": 1},
        scene_objects=("trash",),
    ),
    Recipe(
        name="transfer_cube",
        summary="hand the cube over: the right arm picks it up and passes it to the left",
        example="hand the cube over to the left arm",
        steps=("grasp_cube", "handover_cube"),
        cues={"cube": 2, "handover": 3, "otherhand": 2},
        scene_objects=("cube",),
    ),
    Recipe(
        name="insertion",
        summary="insert the peg into the socket: grasp both, then put the peg in",
        example="insert the peg into the socket",
        steps=("grasp_peg_and_socket", "insert_peg"),
        cues={"peg": 3, "socket": 3, "insert": 3},
        scene_objects=("peg", "socket"),
    ),
    Recipe(
        name="wipe_table",
        summary="wipe the table: pick up the sponge, wipe the dirty patch, put the sponge back",
        example="wipe the dirty patch off the table with the sponge",
        steps=("grasp_sponge", "wipe_patch", "place_sponge|put_back_sponge|return_sponge?"),
        cues={"wipe": 3, "sponge": 3, "stain": 2, "clean": 1, "table": 1},
        scene_objects=("sponge", "stain"),
    ),
    Recipe(
        name="sort_workpiece",
        summary="sort the workpieces by colour (all seen, or the colours you name)",
        example="sort the red and blue workpieces",
        steps=("sort_piece_{k}|sort_workpiece",),
        cues={"sort": 3, "piece": 2, "bycolour": 1, "colour": 0.5},
        scene_objects=("piece",),
        per_colour=True,
    ),
    Recipe(
        name="deliver_tool",
        summary="deliver the tools: go to the tool table, grasp the screw and the pouch, bring them to the workbench, come back",
        example="bring the screw and the pouch to the workbench",
        steps=("move_to_tool_table", "grasp_screw", "grasp_pouch", "move_to_workbench", "put_tools", "return_to_start"),
        cues={"deliver": 1.5, "tool": 3, "screw": 3, "pouch": 3, "tooltable": 3, "workbench": 3},
        scene_objects=(),
    ),
)


@dataclass(frozen=True)
class StepSkills:
    """The library names of single-step abilities (classical skills and task steps said alone)."""

    move_base: str = "move_base"
    home_arms: str = "home_arms"
    open_gripper: str = "open_gripper"
    return_to_start: str = "return_to_start"
    summaries: dict[str, str] = field(
        default_factory=lambda: {
            "move_base": "drive the base to a pose, e.g. 'drive to x 1.0 y 0.5 facing 90 degrees'",
            "home_arms": "bring the arms back to their start pose, e.g. 'home the arms'",
            "open_gripper": "open a gripper, e.g. 'open the left gripper'",
            "return_to_start": "drive back to where the robot started, e.g. 'come back to the start'",
        }
    )


STEP_SKILLS = StepSkills()

SYNONYMS: dict[str, tuple[str, ...]] = {
    # canonical word: words and phrases that mean it (phrases are matched before single words)
    "trash": (
        "rubbish",
        "garbage",
        "litter",
        "waste",
        "junk",
        "debris",
        "wrapper",
        "scrap",
        "empty can",
        "soda can",
        "paper ball",
        "crumpled paper",
        "mess",
    ),
    "bin": (
        "trash can",
        "garbage can",
        "rubbish bin",
        "trash bin",
        "waste bin",
        "garbage bin",
        "recycling bin",
        "waste basket",
        "dustbin",
        "wastebasket",
        "trashcan",
        "basket",
        "bucket",
    ),
    "throw": ("throw away", "throw out", "toss", "chuck", "dump"),
    "dispose": ("get rid of", "dispose of", "discard", "bin it"),
    "clean": ("clean up", "clear away", "clear off", "clear up", "clear", "cleanup"),
    "tidy": ("tidy up", "neaten", "declutter"),
    "cube": ("block", "brick"),
    "handover": ("hand over", "hand off", "handoff", "pass", "transfer", "swap hands", "switch hands", "hand it over"),
    "otherhand": ("other hand", "other arm", "left hand", "left arm", "other gripper", "both hands"),
    "peg": ("rod", "dowel", "plug", "stick"),
    "socket": ("hole", "slot", "sleeve", "housing"),
    "insert": ("put in", "push in", "slide in", "plug in", "fit", "assemble", "mate", "stick in"),
    "wipe": ("wipe down", "wipe off", "scrub", "mop", "polish", "swab", "scour"),
    "sponge": ("cloth", "rag", "towel", "scourer"),
    "stain": ("dirty patch", "dirty spot", "spill", "stain", "smudge", "dirt", "grime", "dirty", "patch", "spot"),
    "table": ("tabletop", "table top", "surface", "desk", "counter"),
    "sort": ("organise", "organize", "classify", "arrange", "separate", "categorise", "categorize", "group"),
    "piece": ("workpiece", "work piece", "part", "component"),
    "bycolour": (
        "by colour",
        "by color",
        "by their colour",
        "by their color",
        "according to colour",
        "according to color",
    ),
    "deliver": ("bring", "fetch", "carry", "transport", "take", "hand me", "pass me", "give me", "get"),
    "tool": ("toolkit", "tool kit", "equipment", "instrument"),
    "screw": ("bolt", "screwdriver"),
    "pouch": ("bag", "sack", "pack"),
    "tooltable": ("tool table", "tool rack", "tool shelf", "tool station", "tool cabinet", "tool bench"),
    "workbench": ("work bench", "work table", "workstation", "work station", "assembly table", "bench"),
}
