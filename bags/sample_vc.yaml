# The agents of bags/sample_vc.mcap: the vc preset's four, with cav1 10 m (preset: 45 m) and
# cav2 15 m (30 m) from their stop lines at frame 0, so that all three peers are within
# 50 m of the ego cav1 for the whole 3 s sample. Every other field is the preset's.
agents:
- name: cav1
  id: 1
  placement: !cav {arm: 2, lane: 0, distance_to_stop_line_m: 10.0, turn: straight, desired_speed_mps: 11.0}
- name: cav2
  id: 2
  placement: !cav {arm: 3, lane: 1, distance_to_stop_line_m: 15.0, turn: straight, desired_speed_mps: 10.0}
- name: rsu1
  id: -1
  placement: !rsu {corner: 0, pole_height_m: 5.0}
- name: rsu2
  id: -2
  placement: !rsu {corner: 2, pole_height_m: 4.5}
