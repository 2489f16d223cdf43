# Variant: rods with Table 2's mass (0.34 kg) instead of the 2.677 kg of the paper's flexible
# rod body (Fig. 9), which the built-in robot uses. With 0.34 kg the reference torques peak at
# about 560 / 240 / 490 N m (the paper's "< 750 N m"), but S1 and S2 deviations come out far
# below the paper's (the light rods are 2.8 times stiffer per unit mass).
# Use: delta-twin study --model config/variants/table2_rods.yaml --out results_table2
robot:
  rod:
    mass_kg: 0.34                    # paper Table 2, m2 = m3
