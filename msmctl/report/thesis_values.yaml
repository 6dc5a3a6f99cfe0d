# The thesis's Tables 5.1-5.4, as printed (/work/shared thesis text, chapter 5), and the unit
# reading msmctl applies to each: thesis value * si_factor = the value in msmctl's SI unit
# (si_units), which is the unit the report compares in. The report's thesis column is this
# file; msmctl.report.thesis reads it and nothing else holds a thesis number.
#
# Why these readings (one argument over the four tables). The thesis headers say mm^2 for
# Tables 5.1-5.3, but the magnitudes cannot all be mm^2. Table 5.3 (simulated actuator,
# 0.22 mm stroke, three 70 um stairs, 10 Hz filter) printed as mm^2 would be RMS errors of
# 10-29 nm, a thousandth of one stair; read as m^2 they are 10-29 um, the size of the PI's
# limit cycle between stairs, so Table 5.3 is read as m^2. Table 5.2 is the same simulation
# (K = 1e6, feedback + feedforward, window [46, 48] s, section 5.3 says so) and its K = 1e6
# row, 9.33e-07, is 2004 times Table 5.3's "Feedback + Feedforward, 0.22 mm" row, 4.6565e-10:
# no unit reading of mm^2 or m^2 makes both true (as m^2 the RMS error would be 1 mm, more
# than the stroke), but a sum of squares over the 2 s window divided by the window's length
# instead of its 4000 samples is 2000 times the MSE; so Table 5.2 is read as m^2 * fs
# (si_factor 1 / 2000). Table 5.1's plant is a unit-scale Preisach model (weights summing to
# 1, output -1..1, section 5.1 gives no stroke) and its K 1e2..1e7 acts on that model, as
# experiments/thesis/table5_1_adaptive.yaml argues; msmctl's plant is that model times
# 1.1e-4 m (0..0.22 mm), so K_msmctl = K_thesis / 1.1e-4 and an MSE in the model's units
# squared is (1.1e-4 m)^2 = 1.21e-8 m^2 per unit^2. Read as printed (mm^2) Table 5.1's best
# MSE would be a 22 um RMS error on a smooth model with an exact feedforward, 40 times what
# msmctl measures at the same loop gain. Table 5.4 states A^2 s and its magnitudes fit (over
# a test of tens of seconds, an RMS coil current of 1-3.5 A), so it is read as printed; the thesis does not
# say how long "the entire test" was, msmctl runs 50 s.
schema: 1
tables:
  table5_1:
    title: "Table 5.1: Adaptive control. Mean Square Error of the adaptive simulation comparing the different gain K"
    quantity: "Mean Square Error"
    metric: mse_m2
    stated_units: "mm^2"
    si_units: "m^2"
    si_factor: 1.21e-8
    reading: "unit-scale model's units squared; msmctl's plant is 1.1e-4 m per unit, so thesis x (1.1e-4)^2 m^2"
    key: K
    key_reading: "K_msmctl = K_thesis / 1.1e-4 (A/(m s)); the thesis's K acts on the unit-scale model"
    k_factor: 9.0909090909e3
    rows:
      - {K: 1.0e2, value: 0.0153}
      - {K: 1.0e3, value: 4.9756e-04}
      - {K: 1.0e4, value: 0.0020}
      - {K: 1.0e5, value: 6.9490e-04}
      - {K: 1.0e7, value: 0.0021}
    conclusions:
      - id: best_k
        text: "the best gain is K = 1e3"
        check: {type: argmin, expect: 1.0e3}
        context: "not the adaptive loop's start state: starting the control phase from the plant's state at the end of identification gives bit-identical MSE in all ten runs (the reference starts at 0 m, so the first current, 0 A, switches every relay off either way), and a bumpless hand-over of the feedforward's integrator changes the MSE by less than 4e-5 relative (K = 1e2 and 1e3, adaptive); best K stays 1e4 either way"
      - id: worst_k
        text: "the lowest gain, K = 1e2, is the worst (the output lags)"
        check: {type: argmax, expect: 1.0e2}
      - id: high_k_small
        text: "high gains (K = 1e5, 1e7) keep the error small: within 5 times the best MSE"
        check: {type: within_factor_of_best, keys: [1.0e5, 1.0e7], factor: 5.0}
        context: "at K h s = 46 and 4600 the relay mesh's feedforward oscillates rail to rail, bounded only by the current limits; neither a warm-started plant nor a bumpless hand-over changes that"
  table5_2:
    title: "Table 5.2: Tuning. Mean Square Error of the simulation with both feedback and feedforward in the period [46-48] seconds"
    quantity: "Mean Square Error"
    metric: mse_m2
    stated_units: "mm^2"
    si_units: "m^2"
    si_factor: 5.0e-4
    reading: "m^2 x fs (a sum of squares over the window divided by its 2 s): thesis / 2000 m^2"
    key: K
    key_reading: "K as printed, A/(m s): the staircase model is in metres in both"
    k_factor: 1.0
    mode: both
    rows:
      - {K: 1.0e6, value: 9.33e-07}
      - {K: 3.0e6, value: 1.23e-06}
      - {K: 1.0e7, value: 1.58e-06}
    conclusions:
      - id: best_k_both
        text: "with feedback + feedforward the best gain is K = 1e6"
        check: {type: argmin, expect: 1.0e6, mode: both}
      - id: best_k_ff
        text: "feedforward alone is best at K = 3e6 (Fig. 5.5; no MSE printed)"
        check: {type: argmin, expect: 3.0e6, mode: feedforward}
  table5_3:
    title: "Table 5.3: Control system simulation. Mean Square Error with sinusoidal input into the period [46-48] seconds"
    quantity: "Mean Square Error"
    metric: mse_m2
    stated_units: "mm^2"
    si_units: "m^2"
    si_factor: 1.0
    reading: "m^2 (as mm^2 the RMS errors would be 10-29 nm, a thousandth of a stair)"
    key: technique_reference
    rows:
      - {technique: feedback, reference: "Sinusoidal 0.22 mm", value: 5.6301e-10}
      - {technique: feedforward, reference: "Sinusoidal 0.22 mm", value: 2.3564e-10}
      - {technique: both, reference: "Sinusoidal 0.22 mm", value: 4.6565e-10}
      - {technique: feedback, reference: "Sinusoidal 0.1 mm", value: 5.3810e-10}
      - {technique: feedforward, reference: "Sinusoidal 0.1 mm", value: 1.0567e-10}
      - {technique: both, reference: "Sinusoidal 0.1 mm", value: 8.5738e-10}
    conclusions:
      - id: ff_best_022
        text: "feedforward is the best technique on the 0.22 mm sine"
        check: {type: best_technique, reference: "Sinusoidal 0.22 mm", expect: feedforward}
      - id: ff_best_01
        text: "feedforward is the best technique on the 0.1 mm sine"
        check: {type: best_technique, reference: "Sinusoidal 0.1 mm", expect: feedforward}
      - id: both_beats_fb_022
        text: "on the 0.22 mm sine feedback + feedforward beats feedback"
        check: {type: compare, reference: "Sinusoidal 0.22 mm", lower: both, higher: feedback}
      - id: both_worse_01
        text: "on the 0.1 mm sine feedback + feedforward is worse than feedback (deleterious at the lowest amplitude)"
        check: {type: compare, reference: "Sinusoidal 0.1 mm", lower: feedback, higher: both}
  table5_4:
    title: "Table 5.4: Control system experiment. Index of the energy consumption during the entire test"
    quantity: "Control cost E = sum i^2 dt"
    metric: energy_A2s
    stated_units: "A^2 s"
    si_units: "A^2 s"
    si_factor: 1.0
    reading: "A^2 s as printed, over the whole run (the thesis's test length is not stated; msmctl 50 s)"
    key: technique_reference
    rows:
      - {technique: feedback, reference: "Sinusoidal 0.22 mm", value: 567.80}
      - {technique: both, reference: "Sinusoidal 0.22 mm", value: 615.29}
      - {technique: feedback, reference: "Sinusoidal 0.1 mm", value: 229.49}
      - {technique: both, reference: "Sinusoidal 0.1 mm", value: 305.26}
      - {technique: feedback, reference: "Slope 0.2 mm", value: 80.50}
      - {technique: both, reference: "Slope 0.2 mm", value: 81.63}
      - {technique: feedback, reference: "Step 0.2 mm", value: 151.32}
      - {technique: both, reference: "Step 0.2 mm", value: 124.62}
      - {technique: feedback, reference: "Step 0.1 mm", value: 91.57}
      - {technique: both, reference: "Step 0.1 mm", value: 57.91}
    conclusions:
      - id: ff_raises_sines
        text: "on sines (high dynamics) the feedforward raises the energy: both > feedback on 0.22 mm and 0.1 mm"
        check: {type: ratio_above, references: ["Sinusoidal 0.22 mm", "Sinusoidal 0.1 mm"], num: both, den: feedback, threshold: 1.0}
      - id: slope_equal
        text: "on the slope the energy is nearly identical: both / feedback within 5 %"
        check: {type: ratio_within, references: ["Slope 0.2 mm"], num: both, den: feedback, tolerance: 0.05}
      - id: ff_lowers_steps
        text: "on steps the PI's limit cycle costs energy the feedforward saves: both at least 10 % below feedback on 0.2 mm and 0.1 mm"
        check: {type: ratio_below, references: ["Step 0.2 mm", "Step 0.1 mm"], num: both, den: feedback, threshold: 0.9}
figures:
  fig3_2:
    title: "Fig. 3.2: initialisation with a pulse train"
    experiment: fig3_2_pulses
    metric: transfer_periods    # computed from the signals (msmctl.report.thesis.transfer_periods)
    key: run                    # one value per run (model), keyed by its grid label
    conclusions:
      - id: transfer_response
        text: "the response crosses a transfer response (two transitions) before it is accommodated: periodic only after more than one pulse period"
        check: {type: all_above, threshold: 1}
        context: "every rate-independent model msmctl has (Preisach, KP, the staircase) wipes its memory out at each saturation, so a 0/5 A pulse train gives the periodic response from the first pulse; the thesis's transfer response is the real actuator's (its spring and the MSM element's first cycles)"
  fig5_4:
    title: "Fig. 5.4: adaptive control, the PI's effect with K = 1e3"
    experiment: fig5_4_adaptive_pi
    metric: mse_m2
    conclusions:
      - id: pi_hurts_adaptive
        text: "the PI regulator has a negative effect on the adaptive loop: feedback + feedforward worse than feedforward alone (by more than 5 % in MSE)"
        check: {type: compare, reference: "Sinusoidal 0.22 mm", lower: feedforward, higher: both, margin: 1.05}
        context: "a small effect in msmctl: the PI's current is about 0.04 A (std) beside the feedforward's 1.3 A, and a shorter identification (15 s, then 5 s of control) turns it around (-2 % in MSE)"
  fig5_8:
    title: "Fig. 5.8: slope reference"
    experiment: fig5_8_slope
    metric: mse_m2
    conclusions:
      - id: ff_near_perfect
        text: "feedforward alone follows the slope almost perfectly: the best technique, RMS error below 1 um"
        check: {type: best_technique, reference: "Slope 0.2 mm", expect: feedforward, max_rmse_m: 1.0e-6}
      - id: both_worse_than_fb
        text: "feedback + feedforward is worse than feedback alone (by more than 5 % in MSE)"
        check: {type: compare, reference: "Slope 0.2 mm", lower: feedback, higher: both, margin: 1.05}
  fig5_9:
    title: "Fig. 5.9: step references"
    experiment: fig5_9_steps
    metric: mse_m2
    conclusions:
      - id: ff_best_steps
        text: "feedforward is the best technique on both steps"
        check: {type: best_technique, reference: ["Step 0.2 mm", "Step 0.1 mm"], expect: feedforward}
