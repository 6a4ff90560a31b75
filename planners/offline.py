"""OfflinePlanner: the embedded default planner, no network.

The instruction grammar (``planners.grammar``) finds what is asked for; the recipes
(``planners.recipes``) say which library skills do it; scene parsing of ``cam_high``
(``planners.scene``) checks that the task's objects are there and supplies arguments such as
which colours of pieces exist. Only library skills ever appear in a plan, and the tree is
validated before it is returned. Anything it cannot do is a ``PlanError`` listing what it can.
"""

from __future__ import annotations

import logging
import re
from typing import Any

from planners.base import Image, Plan, PlanContext, PlanError, check_instruction
from planners.grammar import Intent, parse_instruction
from planners.recipes import COLOURS, RECIPES, STEP_SKILLS, Recipe, StepSkills
from planners.replan import remaining_work
from planners.scene import Scene, parse_scene
from planners.spec import (
    AnyNode,
    ConditionSpec,
    FallbackSpec,
    RetrySpec,
    SequenceSpec,
    SkillNodeSpec,
    problems,
    skill_names,
    tree_to_json,
)
from skills.library import SkillLibrary

log = logging.getLogger(__name__)

_COLOUR_FIELDS = ("colour", "color", "piece", "piece_colour", "piece_color")


class OfflinePlanner:
    """Grammar + scene parsing -> a validated tree of library skills."""

    name = "offline"

    def __init__(
        self,
        recipes: tuple[Recipe, ...] = RECIPES,
        steps: StepSkills = STEP_SKILLS,
        check_scene: bool = True,
        retry_attempts: int = 1,
        replan_retry_attempts: int = 2,
    ) -> None:
        self.recipes = {r.name: r for r in recipes}
        self.steps = steps
        self.check_scene = check_scene
        self.retry_attempts = retry_attempts
        self.replan_retry_attempts = replan_retry_attempts

    # -- what it can do --------------------------------------------------------------------------
    def _resolve(self, step: str, library: SkillLibrary, task: str | None = None) -> str | None:
        """The library name for a recipe step (alternatives ``a|b``, optional ``?``); None if absent.

        A task-qualified name (``deliver_tool.return_to_start``, how a library keeps two tasks'
        skills of the same name apart) wins over the plain one.
        """
        for name in step.rstrip("?").split("|"):
            if "{k}" in name:
                if self._series(name, library, task):
                    return name
                continue
            if task is not None and f"{task}.{name}" in library:
                return f"{task}.{name}"
            if name in library:
                return name
        return None

    @staticmethod
    def _series(template: str, library: SkillLibrary, task: str | None) -> list[str]:
        """Library names of an indexed step (``sort_piece_{k}`` -> sort_piece_1, sort_piece_2, ...), by k."""
        pattern = re.compile(
            "^"
            + ("(?:" + re.escape(f"{task}.") + ")?" if task else "")
            + r"(\d+)".join(re.escape(part) for part in template.split("{k}"))
            + "$"
        )
        found = [(int(m.group(1)), n) for n in library.names() if (m := pattern.match(n))]
        return [n for _, n in sorted(found)]

    def _missing(self, recipe: Recipe, library: SkillLibrary) -> list[str]:
        return [
            s.rstrip("?")
            for s in recipe.steps
            if not s.endswith("?") and self._resolve(s, library, recipe.name) is None
        ]

    def abilities(self, library: SkillLibrary) -> list[str]:
        """What this planner can do with ``library``, one phrase each with an example."""
        out = [f"{r.summary} (e.g. '{r.example}')" for r in self.recipes.values() if not self._missing(r, library)]
        out += [text for kind, text in self.steps.summaries.items() if getattr(self.steps, kind) in library]
        if not out:
            out.append(
                f"nothing: the library's skills ({', '.join(sorted(library.names())) or 'none'}) match no recipe"
            )
        return out

    # -- planning -------------------------------------------------------------------------------
    def plan(
        self,
        instruction: str,
        image: Image | None,
        library: SkillLibrary,
        context: PlanContext | None = None,
    ) -> Plan:
        """Parse, ground in the library (and the scene), validate; or raise ``PlanError``."""
        text = check_instruction(instruction)
        if context is not None and context.original is not None:
            return self._replan(context.original, context, library, "")
        parsed = parse_instruction(text)
        if parsed.negated:
            raise PlanError(
                f"I plan only what to do, not what to avoid: {', '.join(repr(c) for c in parsed.negated)} "
                "says what not to do; leave it out and name the tasks to do",
                abilities=self.abilities(library),
            )
        if parsed.unmatched:
            vague = [f"{part!r} could be {' or '.join(near)}: name the object" for part, near in parsed.hints().items()]
            raise PlanError(
                f"I cannot map {', '.join(repr(u) for u in parsed.unmatched)} (in {text!r}) onto any skill I have"
                + (f" ({'; '.join(vague)})" if vague else ""),
                abilities=self.abilities(library),
            )
        if not parsed.intents:
            raise PlanError(f"I found nothing I can do in {text!r}", abilities=self.abilities(library))
        scene = parse_scene(image) if image is not None else None
        notes: list[str] = []
        if scene is not None:
            notes.append(f"In the scene I see {scene.describe()}.")
        subtrees: list[AnyNode] = []
        trouble: list[str] = []
        understood: list[str] = []
        prev_task: Recipe | None = None
        for intent in parsed.intents:
            kind = self._disambiguate(intent, scene, notes)
            if kind == intent.kind and intent.tied:
                options = " or ".join([intent.kind, *intent.tied])
                trouble.append(f"'{intent.text}' could be {options}; name the task's objects (or give a scene image)")
                continue
            recipe = self.recipes.get(kind)
            if recipe is None:
                if (
                    kind == "return_to_start"
                    and prev_task is not None
                    and prev_task.steps[-1].rstrip("?").split("|")[0] == self.steps.return_to_start
                ):
                    notes.append(f"'{intent.text}' is already the last step of {prev_task.name}.")
                    continue
                nodes = self._step_nodes(intent, kind, library, trouble)
                if nodes:
                    understood.append(f"{kind.replace('_', ' ')} ('{intent.text}')")
                    subtrees.extend(nodes)
                prev_task = None
                continue
            prev_task = recipe
            tree = self._task_tree(recipe, intent, scene, library, trouble, notes)
            if tree is not None:
                understood.append(f"{recipe.name} ('{intent.text}') -> {' -> '.join(skill_names(tree))}")
                subtrees.append(tree)
        if trouble:
            raise PlanError(
                f"I understood {text!r} but cannot plan it:", problems=trouble, abilities=self.abilities(library)
            )
        root: AnyNode = subtrees[0] if len(subtrees) == 1 else SequenceSpec(label=text[:120], children=subtrees)
        if isinstance(root, SkillNodeSpec | RetrySpec):
            root = SequenceSpec(label=text[:120], children=[root])
        reasoning = "I understood: " + "; then ".join(understood) + "."
        if notes:
            reasoning += " " + " ".join(notes)
        if context is not None:
            return self._replan(root, context, library, reasoning)
        self._validate(root, library)
        log.info("offline plan for %r: %s", text, " -> ".join(skill_names(root)))
        return Plan(tree=root, reasoning=reasoning, raw=tree_to_json(root, indent=None), planner=self.name)

    def _replan(self, original: AnyNode, context: PlanContext, library: SkillLibrary, reasoning: str) -> Plan:
        rest = remaining_work(original, context, self.replan_retry_attempts)
        if rest is None:
            raise PlanError(
                f"nothing remains to plan: every skill of the plan is already completed ({', '.join(context.completed)})"
            )
        if isinstance(rest, SkillNodeSpec | RetrySpec):
            rest = SequenceSpec(label="remaining work", children=[rest])
        self._validate(rest, library)
        why = f"Replanning: {context.describe()} Remaining: {' -> '.join(skill_names(rest))}"
        if context.failed_skill:
            why += f" (retrying {context.failed_skill} up to {self.replan_retry_attempts} times)"
        text = (reasoning + " " if reasoning else "") + why + "."
        return Plan(tree=rest, reasoning=text, raw=tree_to_json(rest, indent=None), planner=self.name)

    def _validate(self, tree: AnyNode, library: SkillLibrary) -> None:
        found = problems(tree, library)
        if found:
            raise PlanError("the planned tree does not fit the skill library:", problems=found)

    def _disambiguate(self, intent: Intent, scene: Scene | None, notes: list[str]) -> str:
        """Between close rivals ('clean the table': trash or wipe?), prefer the one whose objects are seen."""
        if not intent.rivals or scene is None:
            return intent.kind
        options = [intent.kind, *intent.rivals]
        seen = [k for k in options if any(scene.has(o) for o in self.recipes[k].scene_objects)]
        if len(seen) == 1 and seen[0] != intent.kind:
            notes.append(f"'{intent.text}' could be {' or '.join(options)}; the scene shows {seen[0]}'s objects.")
            return seen[0]
        return intent.kind

    def _leaf(self, name: str, args: dict[str, Any] | None = None) -> AnyNode:
        node = SkillNodeSpec(name=name, args=args or {})
        if self.retry_attempts > 1:
            return RetrySpec(child=node, attempts=self.retry_attempts)
        return node

    def _step_nodes(self, intent: Intent, kind: str, library: SkillLibrary, trouble: list[str]) -> list[AnyNode]:
        name = getattr(self.steps, kind)
        if name not in library:
            trouble.append(f"'{intent.text}' needs the skill {name!r}, which the library does not have")
            return []
        if kind == "open_gripper":
            return [self._leaf(name, {"arm": arm}) for arm in intent.args.get("arms", ["left", "right"])]
        if kind == "move_base":
            fields = library.get(name).spec.args.model_fields
            args = {k: v for k, v in intent.args.items() if k in fields}
            return [self._leaf(name, args)]
        return [self._leaf(name)]

    def _task_tree(
        self,
        recipe: Recipe,
        intent: Intent,
        scene: Scene | None,
        library: SkillLibrary,
        trouble: list[str],
        notes: list[str],
    ) -> AnyNode | None:
        missing = self._missing(recipe, library)
        if missing:
            trouble.append(
                f"'{intent.text}' is the {recipe.name} task, but the library lacks {', '.join(missing)} "
                f"(library skills: {', '.join(sorted(library.names()))})"
            )
            return None
        if self.check_scene and scene is not None and recipe.scene_objects:
            if not any(scene.has(o) for o in recipe.scene_objects):
                trouble.append(
                    f"'{intent.text}' is the {recipe.name} task, but the scene shows no "
                    f"{' or '.join(recipe.scene_objects)} (I see {scene.describe()})"
                )
                return None
            seen = [o for o in recipe.scene_objects if scene.has(o)]
            where = ", ".join(f"{o} at {scene.find(o)[0].where}" for o in seen)
            notes.append(f"For {recipe.name}: {where}.")
        leaves: list[AnyNode] = []
        for i, step in enumerate(recipe.steps):
            name = self._resolve(step, library, recipe.name)
            if name is None:
                continue
            if "{k}" in name:
                leaves.extend(self._indexed(name, recipe, intent, scene, library, trouble, notes))
                if trouble:
                    return None
            elif recipe.per_colour and i == len(recipe.steps) - 1:
                nodes = self._per_colour(name, intent, scene, library, trouble, notes)
                if nodes is None:
                    return None
                leaves.extend(nodes)
            else:
                leaves.append(self._leaf(name))
        return SequenceSpec(label=recipe.name, children=leaves)

    def _indexed(
        self,
        template: str,
        recipe: Recipe,
        intent: Intent,
        scene: Scene | None,
        library: SkillLibrary,
        trouble: list[str],
        notes: list[str],
    ) -> list[AnyNode]:
        """Skills numbered per object (``sort_piece_1`` ...): each guarded by the task's success check.

        How many objects are in play varies with the layout, so every numbered skill runs only
        while the task is not yet done: ``fallback(condition(<task>_success), skill_k)``.
        """
        names = self._series(template, library, recipe.name)
        if intent.colours:
            trouble.append(
                f"'{intent.text}' names colours, but the library's skills ({', '.join(names)}) go by object number, "
                f"not colour; ask for all of them (e.g. '{recipe.example.split(' the ')[0]} the workpieces')"
            )
            return []
        if scene is not None:
            seen = [b.colour for o in recipe.scene_objects for b in scene.find(o)]
            counts = ", ".join(f"{seen.count(c)} {c}" for c in dict.fromkeys(seen))
            notes.append(f"I see about {len(seen)} pieces ({counts}).")
        guard = f"{recipe.name}_success"
        if guard not in library.checker_names():
            notes.append(f"No {guard} checker, so all {len(names)} numbered skills run.")
            return [self._leaf(n) for n in names]
        notes.append(f"Each of {', '.join(names)} runs only while {guard} does not hold yet.")
        return [
            FallbackSpec(label=f"{n} unless done", children=[ConditionSpec(checker=guard), self._leaf(n)])
            for n in names
        ]

    def _per_colour(
        self,
        name: str,
        intent: Intent,
        scene: Scene | None,
        library: SkillLibrary,
        trouble: list[str],
        notes: list[str],
    ) -> list[AnyNode] | None:
        """One node per colour: ``sort_<colour>_piece`` skills, or one skill with a colour argument."""
        per_skill = {c: n for c in COLOURS for n in (f"sort_{c}_piece", f"sort_{c}") if n in library}
        fields = library.get(name).spec.args.model_fields if name in library else {}
        field = next((f for f in _COLOUR_FIELDS if f in fields), None)
        valid = list(per_skill) or _choices(library, name, field) or list(COLOURS)
        named = [c for c in intent.colours if c in COLOURS]
        seen = [b.colour for b in scene.find("piece")] if scene is not None else []
        seen = list(dict.fromkeys(seen))
        if named:
            colours = named
            if self.check_scene and scene is not None:
                absent = [c for c in named if c not in seen]
                if absent:
                    trouble.append(
                        f"'{intent.text}' asks for {', '.join(absent)} pieces but the scene shows "
                        f"{', '.join(seen) or 'no pieces'}"
                    )
                    return None
        elif scene is not None:
            colours = [c for c in seen if c in valid]
            notes.append(f"Pieces seen, left to right: {', '.join(seen) or 'none'}.")
            if not colours:
                trouble.append(
                    f"'{intent.text}': the scene shows no pieces of a colour I can sort ({', '.join(valid)})"
                )
                return None
        else:
            colours = valid
            notes.append(f"No image, so I sort every colour the skills know: {', '.join(colours)}.")
        bad = [c for c in colours if c not in valid]
        if bad:
            trouble.append(
                f"'{intent.text}': no skill sorts {', '.join(bad)} pieces; sortable colours: {', '.join(valid)}"
            )
            return None
        if per_skill:
            return [self._leaf(per_skill[c]) for c in colours]
        if field is not None:
            return [self._leaf(name, {field: c}) for c in colours]
        return [self._leaf(name)]


def _choices(library: SkillLibrary, name: str, field: str | None) -> list[str]:
    """The enumerated values of an argument, from its JSON Schema (Literal / Enum fields)."""
    if field is None or name not in library:
        return []
    schema = library.get(name).spec.args.model_json_schema()
    prop = schema.get("properties", {}).get(field, {})
    if "enum" in prop:
        return [str(v) for v in prop["enum"]]
    ref = prop.get("$ref") or next((a.get("$ref") for a in prop.get("allOf", []) if "$ref" in a), None)
    if ref:
        target = schema.get("$defs", {}).get(ref.split("/")[-1], {})
        return [str(v) for v in target.get("enum", [])]
    return []
