"""Software-in-the-loop plant: model (1)-(5) with nonsmooth integrators, perturbations,
encoder and actuator models.

``plant.Plant`` (``integrator = "exact"`` event-driven per-mode propagation of ``exact``
with the closed forms of ``gap`` for carts decoupled in the backlash gap and the event search
of ``events``, or ``"substep"`` the Moreau–Jean reference of ``moreau``), ``expm`` (the mode
exponentials), ``sensors.Encoder`` / ``sensors.Actuator``, settings in ``settings``. The
steps are compiled kernels (``ecp210.jit``) on the packed parameters of ``params``: a single
run calls them once a period, the sweep's compiled loop once a period and scenario.
"""
