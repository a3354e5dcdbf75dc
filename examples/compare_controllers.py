"""Compare PI cruise control, a fixed-gamma LMPC and the DP optimum on the built-in real road (arp).

Run: python examples/compare_controllers.py   (about 10 s)
"""

from ecocruise.controllers import LMPC, PI, DPReplay
from ecocruise.dp import solve_dp
from ecocruise.roads_io import load_road
from ecocruise.simulate import simulate

road = load_road("arp")  # or any .gpx / .csv road
v_ref = 25.0  # set point [m/s]
dp = solve_dp(road, v_ref)  # global fuel optimum (paper section 4)
for controller in (PI(), LMPC(gamma=0.003), DPReplay(dp.torque_nm)):
    m = simulate(road, controller, v_ref).metrics  # closed loop on the nonlinear plant
    print(f"{controller.name:18s} {m.avg_speed_mps:6.2f} m/s  {m.fuel_l_per_100km:5.2f} L/100 km  {m.mpg:5.1f} mpg"
          f"  step {m.step_ms_median:.3f} ms")
