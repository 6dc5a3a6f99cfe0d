# Preisach mesh of thesis Appendix A.1: N = 35, thresholds linspace(0.001, 4.99, 35) A,
# L = 630 relays, random density uniform in [1e-9, 1] normalised to sum 1.
type: preisach
n: 35
lo: 0.001
hi: 4.99
density: random
