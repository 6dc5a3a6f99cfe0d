# Product of a 1 Hz and a 0.1 Hz sine around 2.5 A: loops of equal extrema recur, which
# shows the congruency property (thesis Fig. 2.9c).
type: product_sine
label: product_sine
amplitude: 2.5
offset: 2.5
frequencies: [1.0, 0.1]
units: A
clip: [0.0, 5.0]
