"""The vehicle layer above the corners: chassis, tyre and driver blocks, the road, the vehicle
data, its static equilibrium, the SSP system and the manoeuvres.

The blocks (block, chassis, tyre, driver, road) run inside FMUs: Python 3.9 and numpy only.
The rest runs on the build machine and uses the corner's public API (`suspension`).
"""
