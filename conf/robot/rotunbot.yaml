# Rotunbot RT-G-like pendulum-driven sphere (shared/reference/robot-platform.md, public URDF
# resources/robots/Rotunbot/urdf/Rotunbot.urdf). Units: kg, m, kg m², N m, N m s/rad, rad.
# Read by RobotParams.from_config; an unknown key or a bad value is a one-line ValueError.
name: rotunbot
R: 0.4                              # shell radius: 0.8 m diameter (platform table, "shell radius R = 0.4 m")
shell_mass: 27.834                  # URDF shell link mass
shell_inertia_axial: 1.880          # URDF shell Iyy (about the main axle)
shell_inertia_transverse: 2.3605    # mean of URDF shell Ixx 2.360, Izz 2.361 (taken axisymmetric so theta is cyclic)
frame_mass: 30.225                  # URDF frame / main-axle link mass
frame_com_offset: 0.002             # URDF frame COM z = 0.002 m, taken as l_f below the centre; its x offset (-0.082) is dropped so alpha = 0 is the rest pitch
frame_inertia_x: 1.139              # URDF frame Ixx about its COM
frame_inertia_y: 1.097              # URDF frame Iyy
frame_inertia_z: 1.599              # URDF frame Izz
pendulum_mass: 82.8                 # URDF pendulum link mass
pendulum_com_offset: 0.270          # URDF pendulum COM z = -0.270 m below the roll joint (on the centre); x = 0.004 dropped
pendulum_inertia_x: 0.774           # URDF pendulum Ixx about its COM
pendulum_inertia_y: 1.782           # URDF pendulum Iyy
pendulum_inertia_z: 1.491           # URDF pendulum Izz
gravity: 9.81                       # standard gravity
tau_v_max: 26.0                     # main axle: top of the 3.5-26 N m calibrated range (platform notes)
tau_r_max: 13.5                     # steering axle: top of the 3.75-13.5 N m calibrated range (platform notes)
beta_max: 0.5236                    # roll-joint limit +-0.5236 rad (URDF joint limit / action limit)
# Nominal dissipation: chosen, not measured (the URDF has none); small so the flat floor stays
# close to the conservative model; all >= 0, and the energy test sets them to 0. Terrain effects
# (rolling resistance, slip) are added by the terrain module, not here.
rolling_damping: 2.0                # on theta: 2.5 N m at 0.5 m/s, a rolling-resistance coefficient of ~0.005 on tiles
drive_bearing_damping: 0.5          # on theta - alpha: main-axle bearing and gear, ~0.6 N m at 0.5 m/s
roll_bearing_damping: 0.5           # on beta: roll-joint bearing
lean_damping: 1.0                   # on q_r: contact-patch losses when the shell rolls sideways
