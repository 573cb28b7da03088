# yaml-language-server: $schema=task_model.schema.json
# The take-an-elevator task of Iwase, Miura & Shirai (Fig. 2, steps 1-8), built from fragments.
name: take_elevator
description: Go to position P at floor F, taking the elevator (paper Fig. 2).
include: [fragments]

robot:
  name: iwase_miura_shirai_2005
  base: {length_m: 0.5, width_m: 0.5, radius_m: 0.25, max_speed_mps: 0.45}
  arm: {mount_xyz_m: [0.1, 0.0, 0.9], reach_m: 0.6, min_height_m: 0.6, max_height_m: 1.5, tolerance_m: 0.02}
  sensors:
    - {name: laser, type: laser_scanner, pose: [0.2, 0.0, 0.0], height_m: 0.3,
       params: {max_range_m: 10.0, fov_deg: 180.0, resolution_deg: 0.5}}
    - {name: omni_camera, type: omnidirectional_camera, pose: [0.0, 0.0, 0.0], height_m: 1.3,
       params: {stereo: true}}
    - {name: hand_camera, type: camera, pose: [0.15, 0.0, 0.0], height_m: 1.0,
       params: {width_px: 160, height_px: 120, hfov_deg: 60.0}}
    - {name: odometry, type: odometry}

objects:
  elevator:
    description: General elevator model seen by the laser (paper Fig. 8).
    geometric: {shape: two_parallel_lines, door_width_m: [0.8, 1.4], door_recess_m: [0.05, 0.4],
                car_depth_m: [1.2, 2.5], car_width_m: [1.2, 2.5]}
  call_button:
    description: Hall call button.
    geometric: {shapes: [circle, rect], size_m: [0.02, 0.08], height_m: [0.8, 1.4]}
    photometric: {lit: bright, unlit: dark, contrast: ring}
  panel_button:
    description: Destination-floor button on the car's panel.
    geometric: {shapes: [circle, rect], size_m: [0.02, 0.06], height_m: [0.8, 1.5]}
    photometric: {lit: bright, unlit: dark}
  led_device:
    description: The teaching device the user holds while guiding (paper Fig. 5) and holds up to point.
    photometric: {color: red, hue_deg: [345, 15], min_saturation: 0.6}
  floor_display:
    description: >
      The car's floor display, one seven-segment digit on the car's front wall beside the door (+y side
      of the elevator frame), read by the camera to check the arrival.
    geometric: {height_m: 1.5, offset_from_gap_m: 0.075, digit_height_m: 0.09, search_m: 0.12}

knowledge:
  elevator_f1:
    kind: elevator_pose
    params: {floor: 1}
    needs: {model: elevator_model}
    description: Pose of the elevator frame on floor 1, taught by pointing and fitted to the laser scan.
  call_button_f1:
    kind: button_pose_and_view
    params: {floor: 1, object: call_button, direction: up}
    needs: {elevator: elevator_f1, model: button_model}
    description: Hall call button, position in the elevator frame and view template.
  panel_button_f2:
    kind: panel_pose_and_view
    params: {floor: 2, object: panel_button, label: "2"}
    needs: {elevator: elevator_f1, model: panel_button_model}
    description: Button of floor 2 on the car's panel, position in the elevator frame and view template.
  wait_f1:
    kind: wait_pose
    params: {floor: 1, distance_m: 1.0}
    needs: {elevator: elevator_f1, base: robot_base}
    description: Where the robot waits in front of the door (derived).
  route_to_hall:
    kind: route
    params: {floor: 1, frame: "map:1", from: start, to: elevator_hall}
    needs: {device: led_device}
  route_to_goal:
    kind: route
    params: {floor: 2, frame: elevator, from: elevator, to: goal}
    needs: {device: led_device}

task:
  name: go_to_P_at_floor_F
  max_retries: 0  # a failure after the ride cannot be mended by starting over
  subtasks:
    # (1) move to the elevator hall: free movement along the taught route
    - use: move_to_position
      with: {route: route_to_hall, name: move_to_elevator_hall}
    - name: take_elevator_to_floor_F
      max_retries: 0
      subtasks:
        # (2) recognise the elevator, localise in its frame
        - name: localize_elevator
          primitive: sensing_skill
          action: localize_elevator
          needs: {elevator: elevator_f1, model: elevator_model}
          params: {floor: 1}
        - name: board_elevator
          max_retries: 2  # the door closed before the robot got on: call again
          subtasks:
            # (2)-(3) move to the button, push it, verify its light
            - use: push_button
              with: {button: call_button_f1, elevator: elevator_f1, name: move_and_push_call_button}
            # (4) move to the wait position in front of the door
            - name: move_to_wait_position
              primitive: guarded_movement
              action: approach
              needs: {elevator: elevator_f1, target: wait_f1}
            # (5) get on the elevator after the door opens
            - use: wait_and_pass_door
              with: {elevator: elevator_f1, action: enter_car, name: get_on_elevator, floor: 1}
        - name: ride_elevator
          max_retries: 1  # the car did not leave or arrive: push the floor button again
          subtasks:
            # (6) push the destination button inside the car
            - use: push_button
              with: {button: panel_button_f2, elevator: elevator_f1, name: push_button_inside}
            # (7) get off after the door opens at the target floor
            - use: wait_and_pass_door
              with: {elevator: elevator_f1, action: exit_car, name: get_off_elevator, floor: 2}
    # (8) move to the destination position P on floor F
    - use: move_to_position
      with: {route: route_to_goal, name: move_to_position_P}
