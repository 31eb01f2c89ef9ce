"""The material table the EDEM kernels read: ``mat`` (n_objects, N_MAT) float64, one row
per object (EdemSim builds it from params.MaterialParams), its columns named below."""


# material table columns
K_CN = 0        # normal contact spring, N/m
ETA_CN = 1      # normal contact dashpot, N s/m
ETA_CT = 2      # tangential contact dashpot, N s/m
K_P = 3         # pore spring, N/m
ETA_P = 4       # pore spring dashpot, N s/m
BREAK_STRAIN = 5  # pore spring breaks when |dx| > BREAK_STRAIN * rest length
BREAK_ANGLE = 6   # pore spring breaks when relative rotation > BREAK_ANGLE, rad
C_B = 7         # Bond coefficient used in eq. (4), J kg^-1 m^0.5 (per-mass W_I)
R_DUST = 8      # smallest debris size, m
GS_M = 9        # Gaudin-Schuhmann distribution modulus m (1)
COS_HALF_BREAK = 10  # cos(BREAK_ANGLE / 2): rotation test without arccos
N_MAT = 11
