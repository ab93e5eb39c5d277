"""The operator process: the delay-adaptive controller on the received state, over Zenoh.

Lives in the repository's ``operator/`` folder but is imported as ``teleop_operator``: the
folder itself is never a package, so it cannot shadow the standard library's ``operator``.
Run it as ``teleop operator`` or ``python -m teleop_operator``.
"""
