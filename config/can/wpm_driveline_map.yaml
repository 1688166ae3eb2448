# The default driveline DBC (wpm_driveline.dbc) -> wheels. Which frame/signal is which wheel
# is only configuration: a 6x6 or 4x4 uses the first 6 / 4 names; a different wiring edits
# the `codec:` section. The top part (wheel_speeds/wheel_torques) is the generic CanMap used
# by `wpm replay-can`; the `codec:` part is read by msg_adapters.can_codec.
description: wheel_power_manager default driveline, up to 8 wheel drives
dbc: wpm_driveline.dbc
wheel_names: [a1_left, a1_right, a2_left, a2_right, a3_left, a3_right, a4_left, a4_right]
wheel_speeds:
  - {message: DRIVE_STATUS_1, signal: SPEED, wheel: a1_left, unit: rad/s}
  - {message: DRIVE_STATUS_2, signal: SPEED, wheel: a1_right, unit: rad/s}
  - {message: DRIVE_STATUS_3, signal: SPEED, wheel: a2_left, unit: rad/s}
  - {message: DRIVE_STATUS_4, signal: SPEED, wheel: a2_right, unit: rad/s}
  - {message: DRIVE_STATUS_5, signal: SPEED, wheel: a3_left, unit: rad/s}
  - {message: DRIVE_STATUS_6, signal: SPEED, wheel: a3_right, unit: rad/s}
  - {message: DRIVE_STATUS_7, signal: SPEED, wheel: a4_left, unit: rad/s}
  - {message: DRIVE_STATUS_8, signal: SPEED, wheel: a4_right, unit: rad/s}
wheel_torques:
  - {message: DRIVE_STATUS_1, signal: TORQUE, wheel: a1_left, unit: N*m}
  - {message: DRIVE_STATUS_2, signal: TORQUE, wheel: a1_right, unit: N*m}
  - {message: DRIVE_STATUS_3, signal: TORQUE, wheel: a2_left, unit: N*m}
  - {message: DRIVE_STATUS_4, signal: TORQUE, wheel: a2_right, unit: N*m}
  - {message: DRIVE_STATUS_5, signal: TORQUE, wheel: a3_left, unit: N*m}
  - {message: DRIVE_STATUS_6, signal: TORQUE, wheel: a3_right, unit: N*m}
  - {message: DRIVE_STATUS_7, signal: TORQUE, wheel: a4_left, unit: N*m}
  - {message: DRIVE_STATUS_8, signal: TORQUE, wheel: a4_right, unit: N*m}
codec:
  # E2E: byte 0 CRC-8 SAE J1850 over (data ID, bytes 1..n-1), low nibble of byte 1 counter
  e2e: {crc_signal: CRC, counter_signal: ALIVE_COUNTER, max_delta_counter: 3, timeout_s: 0.1}
  commands:
    enable_signal: ENABLE
    classic:   # 3 wheels per 8-byte frame, int16 at 0.5 N*m (+-16000 N*m)
      - {message: WPM_TORQUE_CMD_1, wheels: {TORQUE_A: a1_left, TORQUE_B: a1_right, TORQUE_C: a2_left}}
      - {message: WPM_TORQUE_CMD_2, wheels: {TORQUE_A: a2_right, TORQUE_B: a3_left, TORQUE_C: a3_right}}
      - {message: WPM_TORQUE_CMD_3, wheels: {TORQUE_A: a4_left, TORQUE_B: a4_right}}
    fd:        # CAN FD option: all 8 wheels in one 20-byte frame
      - message: WPM_TORQUE_CMD_FD
        wheels: {TORQUE_1: a1_left, TORQUE_2: a1_right, TORQUE_3: a2_left, TORQUE_4: a2_right, TORQUE_5: a3_left, TORQUE_6: a3_right, TORQUE_7: a4_left, TORQUE_8: a4_right}
  status:     # one frame per drive ECU
    signals: {speed: SPEED, torque: TORQUE, temperature: TEMPERATURE, state: STATE,
              faults: FAULTS}
    frames:
      - {message: DRIVE_STATUS_1, wheel: a1_left}
      - {message: DRIVE_STATUS_2, wheel: a1_right}
      - {message: DRIVE_STATUS_3, wheel: a2_left}
      - {message: DRIVE_STATUS_4, wheel: a2_right}
      - {message: DRIVE_STATUS_5, wheel: a3_left}
      - {message: DRIVE_STATUS_6, wheel: a3_right}
      - {message: DRIVE_STATUS_7, wheel: a4_left}
      - {message: DRIVE_STATUS_8, wheel: a4_right}
  heartbeat: {message: WPM_HEARTBEAT, state: STATE, n_wheels: N_WHEELS, tx_errors: TX_ERRORS}
