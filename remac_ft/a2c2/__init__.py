"""A2C2 ("Leave No Observation Behind", arXiv 2509.23224): a small residual head that
corrects every executed action of a frozen chunking policy from the *latest* observation.

* ``head``: the head itself, a plain ``nn.Module`` (normalized units);
* ``data``: training examples (a chunk's start observation, the observations along it, the
  demonstration chunk);
* ``train``: its Lightning training against a frozen policy's chunks (``remac-ft fit
  remac.method=a2c2``), written to ``RUN/a2c2/<policy>``;
* ``store``: saving and loading a head, checked against the policy it was trained on;
* ``runner``: the head in the robot's units (``execution.strategies.CorrectedStrategy``
  applies it per executed action in the simulator and the real-time runner);
* ``robot``: the head in ``remac-ft robot``, bound to the served policy's fingerprint.
"""
