# yaml-language-server: $schema=task_model.schema.json
# Reusable task fragments (Iwase, Miura & Shirai: "a repertoire of typical operations").
# A task includes one with `use: <name>` and `with: {param: value}`; `{param}` is replaced everywhere.
name: fragments
description: Typical operations shared by task models.

fragments:
  move_to_position:
    description: Free movement along a route taught by guiding (paper steps 1 and 8).
    params: {route: null, name: "move_to_{route}"}
    task:
      name: "{name}"
      primitive: free_movement
      action: follow_route
      needs: {route: "{route}", device: led_device}
    knowledge:
      "{route}":
        kind: route
        needs: {device: led_device}
        description: The trace of the guided movement, learned by following the person's LED device.

  push_button:
    description: >
      Move where the arm reaches the button, push it with visual feedback, verify its light turned on
      (paper steps 2-3 outside the car and 6 inside; Fig. 3).
    params:
      button: null
      elevator: null
      approach: "approach_{button}"
      name: "move_and_push_{button}"
    task:
      name: "{name}"
      max_retries: 2
      subtasks:
        - name: move_to_button
          primitive: guarded_movement
          action: approach
          needs: {elevator: "{elevator}", target: "{approach}"}
        - name: push_button
          primitive: hand_motion
          action: push_button
          needs: {elevator: "{elevator}", button: "{button}", arm: robot_arm}
        - name: verify_button_lit
          primitive: sensing_skill
          action: verify_button_lit
          needs: {elevator: "{elevator}", button: "{button}"}
    knowledge:
      "{approach}":
        kind: approach_pose
        needs: {elevator: "{elevator}", button: "{button}", arm: robot_arm, base: robot_base}
        description: Base pose in front of the button within the arm's reach (derived).

  wait_and_pass_door:
    description: Wait until the laser sees the door open, then drive through it (paper steps 5 and 7).
    params: {elevator: null, action: enter_car, name: "{action}", floor: 0}
    task:
      name: "{name}"
      max_retries: 1
      subtasks:
        - name: wait_door_open
          primitive: sensing_skill
          action: wait_door_open
          needs: {elevator: "{elevator}", door: elevator_model, display: floor_display_model}
          params: {floor: "{floor}"}
        - name: "{action}"
          primitive: guarded_movement
          action: "{action}"
          needs: {elevator: "{elevator}", base: robot_base}
          params: {floor: "{floor}"}

knowledge:
  robot_arm: {kind: model, from_model: robot.arm}
  robot_base: {kind: model, from_model: robot.base}
  led_device: {kind: model, from_model: objects.led_device}
  elevator_model: {kind: model, from_model: objects.elevator}
  button_model: {kind: model, from_model: objects.call_button}
  panel_button_model: {kind: model, from_model: objects.panel_button}
  floor_display_model: {kind: model, from_model: objects.floor_display}
