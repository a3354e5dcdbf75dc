"""Quick start: load a road, look at the paper's vehicle model around the cruise point."""

from ecocruise import FORD_ESCAPE_2015 as car
from ecocruise import linearize
from ecocruise.model import equilibrium_torque_nm, fuel_rate_kg_h, load_road

road = load_road("rp1")  # or a .gpx / .csv path
print(road.stats())
t0 = equilibrium_torque_nm(30.0, 0.0, car)  # 120.2 Nm holds 30 m/s on the flat
print(f"{float(fuel_rate_kg_h(30.0, t0, car)):.2f} kg/h at 30 m/s")  # 4.52 kg/h (eq. 2, Table 1)
lin = linearize(car, 30.0)  # eq. 6a and the linear fuel fit of section 3
print(lin)
