"""Compare PI cruise control, the eco MPC, the paper's fixed-gamma LMPC and the DP optimum on the real road arp.

Run: python examples/compare_controllers.py   (about 15 s)

Fuel is kinetic-energy corrected (``fuel_ke_kg``: a run that ends faster has not yet burnt that energy); for
savings at exactly equal average speed, fit a PI line (``ecocruise.evaluation.fit_pi_line``) as ``reproduce``
does.
"""

from ecocruise.control import LMPC, PI, DPReplay, EcoLMPC, simulate
from ecocruise.model import FORD_ESCAPE_2015, load_road
from ecocruise.optimal import solve_dp
from ecocruise.plant import PlantParams

road = load_road("arp")  # or any .gpx / .csv road
v_ref = 25.0  # set point [m/s]
dp = solve_dp(road, v_ref, FORD_ESCAPE_2015)  # global fuel optimum (paper section 4)
lag = FORD_ESCAPE_2015.powertrain.torque_time_constant_s  # the replay compensates the engine's torque lag
plant = PlantParams(vehicle=FORD_ESCAPE_2015)  # the DP replay carries no vehicle: the plant says which
car = FORD_ESCAPE_2015
controllers = (PI(params=car), EcoLMPC(params=car), LMPC(gamma=0.003, params=car), DPReplay(dp.torque_nm, lag_s=lag))
for controller in controllers:
    m = simulate(road, controller, v_ref, plant_params=plant).metrics  # closed loop on the nonlinear plant
    print(f"{controller.name:18s} {m.avg_speed_mps:6.2f} m/s  {1000 * m.fuel_ke_kg:6.1f} g KE-corrected  "
          f"{m.mpg:5.1f} mpg  {m.coast_entries:3d} coasts  step {m.step_ms_median:.3f} ms")
