# Lemniscate of Gerono of eq. 36: X = scale·sin(rate·t), Y = scale·sin(rate·t)·cos(rate·t).
name: gerono
scale: 8.0          # m, eq. 36
rate: 0.0625        # 1/s, eq. 36 (t/16)
t_end: 100.53096491487338  # s, 32π as in Section IV.C
