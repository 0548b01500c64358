# Sine wave of eq. 35: X = speed·t, Y = amplitude·sin(omega·t), φ = atan(cos(0.25 t)) for the paper's values.
name: sine
speed: 0.5          # m/s, eq. 35
amplitude: 2.0      # m, eq. 35
omega: 0.25         # rad/s, eq. 35
t_end: 37.69911184307752   # s, 12π as in Section IV.A
