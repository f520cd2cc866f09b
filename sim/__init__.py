"""Software-in-the-loop plant: model (1)-(5) with nonsmooth integrators, perturbations,
encoder and actuator models.

``plant.Plant`` (scalar; ``integrator = "exact"`` event-driven per-mode propagation, or
``"substep"`` the Moreau–Jean reference of ``moreau``), ``batch.BatchPlant`` (N scenarios over
numpy arrays), ``sensors.Encoder`` / ``sensors.Actuator``, settings in ``params``.
"""
