"""Task-model files: validation errors with file/line/field, fragments, analysis of the elevator model."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest

from visnav.errors import DataFormatError
from visnav.teaching.analysis import analyse
from visnav.teaching.model import SCHEMA_PATH, load_task_model, task_model_json_schema

FRAGMENTS = """\
fragments:
  go:
    params: {route: null, name: "go_{route}"}
    task: {name: "{name}", primitive: free_movement, action: follow_route, needs: {route: "{route}"}}
    knowledge:
      "{route}": {kind: route}
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def error_of(path: Path) -> DataFormatError:
    with pytest.raises(DataFormatError) as info:
        load_task_model(path)
    return info.value


def test_elevator_model_loads_with_fragments_reused():
    model = load_task_model("take_elevator")
    actions = [s.action for s in model.steps]
    # paper Fig. 2, steps 1-8
    assert actions == [
        "follow_route",
        "localize_elevator",
        "approach",
        "push_button",
        "verify_button_lit",
        "approach",
        "wait_door_open",
        "enter_car",
        "approach",
        "push_button",
        "verify_button_lit",
        "wait_door_open",
        "exit_car",
        "follow_route",
    ]
    text = model.describe()
    assert text.count("<- fragment push_button") == 2
    assert text.count("<- fragment move_to_position") == 0  # a primitive fragment shows as the primitive
    # the fragment's parameters were substituted: each use defines its own approach pose
    assert model.pieces["approach_call_button_f1"].needs["button"] == "call_button_f1"
    assert model.pieces["approach_panel_button_f2"].needs["button"] == "panel_button_f2"
    assert model.pieces["robot_arm"].value["reach_m"] == pytest.approx(0.6)
    assert {s.primitive for s in model.steps} == {
        "free_movement",
        "guarded_movement",
        "hand_motion",
        "sensing_skill",
    }


def test_elevator_model_analysis_given_missing_derivable_and_order():
    model = load_task_model("take_elevator")
    a = analyse(model)
    assert a.missing == ("route_to_hall", "elevator_f1", "call_button_f1", "panel_button_f2", "route_to_goal")
    assert set(a.derivable) == {"approach_call_button_f1", "wait_f1", "approach_panel_button_f2"}
    assert set(a.given) == {
        "led_device",
        "elevator_model",
        "button_model",
        "panel_button_model",
        "floor_display_model",
        "robot_arm",
        "robot_base",
    }
    assert a.queries_expected == 5
    # topological: the elevator before the buttons expressed in its frame
    order = list(a.ask_order)
    assert order.index("elevator_f1") < order.index("call_button_f1")
    # already-known pieces are not asked, and their dependencies are not required again
    b = analyse(model, known={"elevator_f1", "route_to_hall"})
    assert b.missing == ("call_button_f1", "panel_button_f2", "route_to_goal")
    c = analyse(model, known=set(a.missing) | set(a.derivable))
    assert c.missing == () and c.derivable == ()


def test_schema_exported_matches_the_models():
    schema = task_model_json_schema()
    assert "task" in schema["properties"] and "fragments" in schema["properties"]
    shipped = json.loads(SCHEMA_PATH.read_text())
    assert shipped == schema, "run visnav.teaching.model.write_json_schema() after changing the format"


def test_bad_field_names_file_line_and_field(tmp_path):
    path = write(
        tmp_path,
        "m.yaml",
        """\
        knowledge:
          r: {kind: route}
        task:
          name: root
          subtasks:
            - {name: a, primitive: free_movement, action: follow_route, needs: {route: r}}
            - name: b
              primitive: flying
              action: fly
        """,
    )
    err = error_of(path)
    assert err.path == path and err.line == 8
    assert "task.subtasks[1].primitive" in str(err)


def test_typo_key_is_an_error_with_its_line(tmp_path):
    path = write(
        tmp_path,
        "m.yaml",
        """\
        knowledge:
          r: {kind: route, neds: {}}
        task: {name: a, primitive: free_movement, action: go, needs: {route: r}}
        """,
    )
    err = error_of(path)
    assert err.line == 2 and "knowledge.r.neds" in str(err)


def test_yaml_syntax_error_has_a_line(tmp_path):
    path = write(tmp_path, "m.yaml", "task:\n  name: [unclosed\n  other: 1\n")
    err = error_of(path)
    assert err.line is not None and "YAML syntax" in str(err)


def test_unknown_reference_names_line(tmp_path):
    path = write(
        tmp_path,
        "m.yaml",
        """\
        knowledge:
          button: {kind: button_pose_and_view, needs: {elevator: elevatr}}
        task: {name: a, primitive: hand_motion, action: push_button, needs: {button: button}}
        """,
    )
    model = load_task_model(path)
    with pytest.raises(DataFormatError) as info:
        analyse(model)
    assert (
        info.value.line == 2
        and "elevatr" in str(info.value)
        and "knowledge.button.needs.elevator" in str(info.value)
    )


def test_unknown_reference_from_a_step(tmp_path):
    path = write(
        tmp_path,
        "m.yaml",
        """\
        task:
          name: a
          primitive: hand_motion
          action: push_button
          needs: {button: nothing}
        """,
    )
    with pytest.raises(DataFormatError) as info:
        analyse(load_task_model(path))
    assert info.value.line == 5 and "task.needs.button" in str(info.value)


def test_cycle_is_an_error_naming_the_cycle(tmp_path):
    path = write(
        tmp_path,
        "m.yaml",
        """\
        knowledge:
          a: {kind: route, needs: {x: b}}
          b: {kind: route, needs: {x: c}}
          c: {kind: route, needs: {x: a}}
        task: {name: t, primitive: free_movement, action: go, needs: {route: a}}
        """,
    )
    with pytest.raises(DataFormatError) as info:
        analyse(load_task_model(path))
    msg = str(info.value)
    assert "cycle" in msg and info.value.line in (2, 3, 4)
    assert all(n in msg for n in "abc")


def test_fragment_errors_unknown_fragment_and_parameter(tmp_path):
    write(tmp_path, "lib.yaml", FRAGMENTS)
    path = write(
        tmp_path,
        "m.yaml",
        """\
        include: [lib]
        task:
          name: t
          subtasks:
            - use: go
              with: {route: r1}
            - use: goo
        """,
    )
    err = error_of(path)
    assert err.line == 7 and "unknown fragment 'goo'" in str(err)
    path = write(
        tmp_path,
        "m2.yaml",
        """\
        include: [lib]
        task:
          name: t
          subtasks:
            - use: go
              with: {rute: r1}
        """,
    )
    err = error_of(path)
    assert err.line == 6 and "no parameter 'rute'" in str(err)


def test_fragment_used_twice_defines_two_pieces(tmp_path):
    write(tmp_path, "lib.yaml", FRAGMENTS)
    path = write(
        tmp_path,
        "m.yaml",
        """\
        include: [lib]
        task:
          name: t
          subtasks:
            - {use: go, with: {route: r1}}
            - {use: go, with: {route: r2}}
        """,
    )
    model = load_task_model(path)
    assert [s.path for s in model.steps] == ["t/go_r1", "t/go_r2"]
    assert analyse(model).missing == ("r1", "r2")


def test_missing_include_and_circular_include(tmp_path):
    path = write(
        tmp_path, "m.yaml", "include: [nowhere]\ntask: {name: a, primitive: free_movement, action: go}\n"
    )
    err = error_of(path)
    assert err.line == 1 and "nowhere" in str(err)
    write(tmp_path, "x.yaml", "include: [y]\n")
    write(tmp_path, "y.yaml", "include: [x]\n")
    path = write(tmp_path, "z.yaml", "include: [x]\ntask: {name: a, primitive: free_movement, action: go}\n")
    assert "circular include" in str(error_of(path))


def test_node_with_two_shapes_is_rejected(tmp_path):
    path = write(
        tmp_path,
        "m.yaml",
        """\
        task:
          name: t
          primitive: free_movement
          action: go
          subtasks: [{name: u, primitive: free_movement, action: go}]
        """,
    )
    err = error_of(path)
    assert err.line == 1 and "exactly one of" in str(err)


def test_primitive_types_of_the_format_match_the_interface():
    from typing import get_args

    from visnav.teaching.model import TaskNodeSpec
    from visnav.teaching.procedures import PRIMITIVE_TYPES

    annotation = TaskNodeSpec.model_fields["primitive"].annotation
    literal = next(a for a in get_args(annotation) if get_args(a))
    assert set(get_args(literal)) == set(PRIMITIVE_TYPES)


def test_undefined_parameter_inside_a_fragment_names_the_fragment_line(tmp_path):
    write(tmp_path, "lib.yaml", """\
        fragments:
          go:
            params: {route: null}
            task: {name: go, primitive: free_movement, action: follow_route, needs: {route: "{rout}"}}
        """)
    path = write(tmp_path, "m.yaml", "include: [lib]\ntask: {use: go, with: {route: r}}\n")
    err = error_of(path)
    assert err.path.name == "lib.yaml" and err.line == 4
    assert "unknown fragment parameter {rout}" in str(err)
