"""Identification of the films (and the moving mass) from a bag: the emulator, the observer
and the controller's model become a twin of the device that was recorded.

``recording`` puts a bag's measurements on one time grid, ``model`` is the force the plant
needs along the recorded motion (Eq 14-21), ``fit`` fits the chosen parameters to the
load-cell force by least squares and says what the data cannot tell, ``output`` writes the
parameter file, the JSON and the figure.
"""
