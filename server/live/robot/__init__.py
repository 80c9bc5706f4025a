"""The robot side of the live path.

- :mod:`~server.live.robot.robot_sim`: the simulated ankle robot, published in real time.
- :mod:`~server.live.robot.bridge`: a hardware driver's raw frames (UDP or stdin) republished
  on Zenoh with the robot's liveliness token.
- :mod:`~server.live.robot.controller`: the controller's messages (state, commands, answers)
  and the modes a robot runs; :mod:`~server.live.robot.robot_control` is the simulated
  robot's controller endpoint.
- :mod:`~server.live.robot.command_client`: the API's client that commands a robot and
  reads its last state; :mod:`~server.live.robot.check_run` runs the daily robot check on a
  streaming robot.
"""
