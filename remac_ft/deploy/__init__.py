"""Networked asynchronous inference (SPEC section 10): a gRPC policy server and a robot client.

``remac-ft serve`` (``server.PolicyServer``) answers chunk requests with the evaluation
harness's strategies; ``client.RobotClient`` runs the robot's control loop against it,
carrying the prefix and the delay estimate with every query. The wire format is
``policy.proto`` (arrays as dtype + shape + raw bytes; no pickle anywhere); the generated
modules are committed and ``python -m remac_ft.deploy.regen`` rebuilds them.
"""
