import numpy as np, scipy.linalg as la, sys
from topology import load_case
from plant_sim.model import build_plant, rhs, jacobian
c = load_case(sys.argv[1] if len(sys.argv)>1 else "five_bus")
p, x0 = build_plant(c)
ng=c.gens.n
u = np.zeros(ng); s=np.ones(c.loads.n); m=np.ones(c.res.n)
f = rhs(p,x0,u,s,m)
print("n", p.n, "max|f0|", np.abs(f).max())
J = jacobian(p,x0,s,m).toarray()
ev = la.eigvals(J)
ev = ev[np.argsort(-ev.real)]
for e in ev[:14]: print(f"{e.real:10.4f} {e.imag/2/np.pi:10.3f} Hz  zeta={-e.real/abs(e) if abs(e)>0 else 0:.4f}")
print("fastest", ev[-3:])
print("PF gens P MW", p.p_ref*c.s_base_mva, "E", p.E)
