"""Physical constants (SI, exact since 2019), in one place for every module."""

#: speed of light in vacuum, m/s
C_M_S = 299792458.0
#: Boltzmann constant, J/K
BOLTZMANN_J_K = 1.380649e-23
