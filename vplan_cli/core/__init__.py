"""The numerical core: no files, no terminal. Equation numbers cite Liang, Huang, Wang (2013)."""
