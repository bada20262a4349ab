"""The flight controller: switched-LPV law, dwell-time supervisor and switching-signal checker.

Pure code (numpy and the contract only; never cvxpy or ``design``), shared by the offline
simulation ``hsv sim`` and the real-time controller process.
"""
