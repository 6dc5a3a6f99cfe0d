# Thesis Figs. 3.10-3.12 (section 3.3): the inversion-free feedforward (eq. 3.4,
# u = K * integral(r - H_m(u)), the model regulated by a high-gain integral loop) with
# K = 1e7: the hysteresis to invert and the result of the inversion (Fig. 3.10), the
# feedforward current it generates and the reference-output relation, "similar to the
# desired linear ramp with unitary slope" (Fig. 3.11), and the system's time evolution
# under feedforward alone (Fig. 3.12). The thesis names neither the model nor the
# reference here: msmctl runs feedforward alone (the model is the plant's own) on two
# plants with normalised G + 2 ms delay: the random 35x35 Preisach mesh of chapter 2 in
# metres (0..0.22 mm, as Table 5.1's plant is scaled) and the actuator's staircase of
# Appendix B.2 (thesis_actuator.yaml), tracking the 0.22 mm sine at 0.5 Hz for 10 s (the
# figures need a few periods, not the 50 s of chapter 5), MSE over the last period.
# K = 1e7 A/(m s), read as Tables 5.2-5.4 read it (the models are in metres).
# Measured (about 1.2 s for both runs): reproduced on the Preisach plant. K h s = 0.49
# (below the discrete limit 2); over [8, 10] s the displacement follows the reference with
# 2.53 um RMS (10.4 um at most, 1.2 % of the stroke), x against r is a line of slope 1.002
# (Fig. 3.11b), and the feedforward current traces the inverse of the major loop
# (Fig. 3.10b). What is left is the 35x35 mesh's staircase (a row of relays switches at
# once: steps of 6.3 um median, 14.3 um at most) and the slope 0 after every reversal, not
# eq. 3.7's lag: the model's error is 6.2 / 3.0 / 2.3 / 1.8 um RMS at K = 1e6 / 3e6 / 1e7 /
# 3e7 (eq. 3.7 alone would give 1/K; at K = 1e6, with the model's local slope, it gives
# the mid-stroke error: 5.4 against 6.4 um). On the actuator's staircase K = 1e7 is K h s = 7.6, flagged: the
# feedforward dithers between the ramps, 19.5 um RMS (60 um at most), as Fig. 5.5 shows.
# Report figures: fig3_10.png, fig3_11.png, fig3_12.png.
schema_version: 1
name: fig3_10_inversion
kind: tracking
description: Thesis Figs. 3.10-3.12, the inversion-free feedforward with K = 1e7.
seed: 0
sim: {fs: 2000.0, duration: 10.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/ideal.yaml}
controller:
  include: controller/thesis_pi.yaml
  mode: feedforward
  feedforward: {K: 1.0e7}
reference: {include: references/sine_0_22mm.yaml}
window: [8.0, 10.0]
grid:
  plant.hysteresis:
    - {include: hysteresis/thesis_mesh35.yaml, scale: 1.1e-4, offset: 1.1e-4}  # 0..0.22 mm
    - {include: hysteresis/actuator_piecewise.yaml}                             # staircase
