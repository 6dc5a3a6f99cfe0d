# Thesis Figs. 2.11-2.12 (section 2.3): two normalised Preisach densities mu(alpha, beta) on
# the same plane (Fig. 2.11) and their effect on the output and on the loop's shape
# (Fig. 2.12): "the density function affects the shape of the hysteresis model". The thesis
# names neither density nor input: msmctl uses the 35x35 mesh of Appendix A.1 (L = 630) with
# the random density of Fig. 2.7 and a gaussian one (centre alpha = 3.0 A, beta = 2.0 A,
# width 1 A: msmctl's default, the smooth plant of Table 5.1), unit-scale outputs, driven by
# the 1 Hz sine over 0..5 A of Fig. 2.9a for 3 s (three identical major loops).
# Measured (msmctl run, about 1 s for both runs): reproduced. The loop area (the integral
# of y du over one period) is 3.39 A for the random density and 2.89 A for the gaussian,
# each within 0.03 % of sum 2 mu_i (alpha_i - beta_i) over the stored relays; the rising
# branch covers the middle half of its swing within 1.17 A of input (2.65-3.82 A) for the
# gaussian density against 1.91 A (2.50-4.41 A) for the random one: the gaussian loop is
# narrower and steeper, as the thesis says a density shapes the loop. Report figures:
# fig2_11.png (the densities), fig2_12.png (output against time, the loops).
schema_version: 1
name: fig2_11_density
kind: hysteresis
description: Thesis Figs. 2.11-2.12, two Preisach densities and the loops they give.
seed: 0
sim:
  fs: 2000.0
  duration: 3.0
model:
  include: hysteresis/thesis_mesh35.yaml
input:
  include: signals/sine_0_5A.yaml
grid:
  model.density: [random, gaussian]
