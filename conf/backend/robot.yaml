# Robot backend: torques to the robot's motor/IMU bridge over UDP, 50 Hz state frames back
# (docs/robot-protocol.md). Paced by the wall clock. Try it against the emulator:
#   sphere-track robot-emulator --port 47210 --bridge-port 47211 &
#   sphere-track run backend=robot planner=mpc uncertainty=none
name: robot
host: 127.0.0.1          # address this end binds; loopback unless you mean to reach a real bridge on the LAN
port: 47210              # port this end binds, where the bridge sends state frames (0 = any free port; the bridge must then reply to the sender)
bridge_host: 127.0.0.1   # the bridge's address; state frames from any other address are rejected
bridge_port: 47211       # the bridge's port; frames from another port are rejected too
link_timeout_ms: 100     # watchdog: five missed 50 Hz frames without a valid one -> STOP and abort (exit 3)
connect_timeout_ms: 3000 # reset(): how long to repeat HELLO before giving up on the bridge
hello_interval_ms: 50    # reset(): HELLO repeat period (a lost HELLO costs one period)
stop_repeat: 10          # STOP frames sent on watchdog, end of run, Ctrl-C: one lost datagram must not leave the robot driving
stop_interval_ms: 10     # spacing of those STOP frames: 10 x 10 ms covers a 100 ms loss burst
key_file: null           # pre-shared key file (sphere-track robot-keygen; mode 0600): protocol v2, every frame authenticated; only this path is stored in configs and logs
insecure: false          # true allows the unauthenticated protocol v1 off loopback (anyone on that LAN could drive the robot)
