# Thesis Fig. 3.2 (section 3.1): the actuator initialised by a pulse train. On the real
# actuator the first pulses give a "transfer" response that crosses two transitions before
# it settles on the "accommodated" response, which then stays nearly constant; the thesis
# rules out warm-up and blames the memorised initial state. The thesis gives no pulse
# parameters: msmctl uses 0/5 A pulses, 1 s period, half duty (signals/pulse_train_init.yaml)
# for 8 s, on its two models of the actuator: the staircase of Appendix B.2 and the three KP
# operators of section 4.3 (both from their fresh state, 0 m: negative saturation). A
# hysteresis spec is the model's own response (no G, no sensor), the nearest msmctl has:
# the spec language has no initial state to set and no actuator memory beyond the model's.
# Measured (about 1 s): NOT reproduced. Both models are accommodated from the first pulse:
# 220 um during every pulse, 0 m between them, every 1 s period identical to the first to
# the bit. A rate-independent model with the wiping-out property (Preisach, KP, the
# staircase) forgets its history at each saturation, so a 0/5 A pulse train gives its
# periodic response at once; the thesis's two-step transfer response is a property of the
# real actuator (its spring and the MSM element's first cycles) that no model in msmctl
# has. Report figure: fig3_2.png.
schema_version: 1
name: fig3_2_pulses
kind: hysteresis
description: Thesis Fig. 3.2, the actuator's models driven by the initialisation pulse train.
seed: 0
sim:
  fs: 2000.0
  duration: 8.0
model:
  include: hysteresis/actuator_piecewise.yaml
input:
  include: signals/pulse_train_init.yaml
grid:
  model:
    - include: hysteresis/actuator_piecewise.yaml   # the staircase of Appendix B.2
    - include: hysteresis/actuator_kp3.yaml         # three KP operators (section 4.3)
