#!/usr/bin/env python3
"""Steps a dynamic three-tank run takes with three one-step methods under afdi's step-size
control (numerics/ode/driver.rs: the same first step, landing rule, factors and exponents), at the
dynamic reproduction's five designs: the probe behind the choice of the Rosenbrock method for the
Monte Carlo runs (README, "Monte Carlo runs by a Rosenbrock method").

    python3 benches/probes/integrator_steps.py [RUNS_PER_SCENARIO]   # default 4

Plain Python (no NumPy). Prints, per design and method, the mean accepted and rejected steps a
run and the largest output error against an SDIRK run at rtol 1e-10, over RUNS_PER_SCENARIO
parameter draws per scenario (Python's `random`, seed 1: not afdi's streams). The SDIRK stages
here are solved by full Newton iterations to 1e-12, where afdi's values-only SDIRK steps used a
simplified Newton iteration, so only the step counts compare, not the errors.
"""
import math, random
A_T=0.0154; AP=5e-5; G=9.81; EPS=1e-6
def orifice(dh): return dh*math.sqrt(2*G)/math.sqrt(math.sqrt(dh*dh+EPS*EPS))
def dorifice(dh):
    s=dh*dh+EPS*EPS; r=s**0.25
    return math.sqrt(2*G)*(1/r - dh*dh/(2*s*r))
def rhs(x,u,xi):
    h1,h2,h3=x; a,rf,c1,c2,c3=xi
    q13=c1*orifice(h1-h3)*AP; q32=c3*orifice(h3-h2)*AP; q20=c2*(rf*rf*math.pi+AP)*orifice(h2)
    return [(a*u[0]-q13)/A_T,(q32-q20+u[1])/A_T,(q13-q32)/A_T]
def jac(x,u,xi):
    h1,h2,h3=x; a,rf,c1,c2,c3=xi
    d13=c1*dorifice(h1-h3)*AP/A_T; d32=c3*dorifice(h3-h2)*AP/A_T; d20=c2*(rf*rf*math.pi+AP)*dorifice(h2)/A_T
    return [[-d13,0,d13],[0,-d32-d20,d32],[d13,d32,-d13-d32]]
def head_for_flow(q,area):
    s=q/(area*math.sqrt(2*G)); s2=s*s
    return s*math.sqrt(s2*0.5+math.sqrt(s2*s2*0.25+EPS*EPS))
def steady(u,xi):
    a,rf,c1,c2,c3=xi; q=a*u[0]
    h2=head_for_flow(u[1]+q,c2*(rf*rf*math.pi+AP)); h3=h2+head_for_flow(q,c3*AP); h1=h3+head_for_flow(q,c1*AP)
    return [h1,h2,h3]
def solve(M,b):
    n=len(b); M=[r[:] for r in M]; b=b[:]
    for k in range(n):
        p=max(range(k,n),key=lambda i:abs(M[i][k])); M[k],M[p]=M[p],M[k]; b[k],b[p]=b[p],b[k]
        for i in range(k+1,n):
            f=M[i][k]/M[k][k]
            for j in range(k,n): M[i][j]-=f*M[k][j]
            b[i]-=f*b[k]
    x=[0]*n
    for i in reversed(range(n)):
        x[i]=(b[i]-sum(M[i][j]*x[j] for j in range(i+1,n)))/M[i][i]
    return x
def mat(c,J,d=1.0): return [[(d if i==j else 0)-c*J[i][j] for j in range(3)] for i in range(3)]
GA=0.25
SA=[[0.25,0,0,0,0],[0.5,0.25,0,0,0],[17/50,-1/25,0.25,0,0],[371/1360,-137/2720,15/544,0.25,0],[25/24,-49/48,125/16,-85/12,0.25]]
SBH=[59/48,-17/96,225/32,-85/12,0]
stats={}
def sdirk(x,h,u,xi):
    J=jac(x,u,xi); M=mat(h*GA,J); k=[]; Y=None
    for s in range(5):
        base=[x[i]+h*sum(SA[s][j]*k[j][i] for j in range(s)) for i in range(3)]
        Y=base[:] if s==0 else [base[i]+h*GA*k[-1][i] for i in range(3)]
        for it in range(50):
            f=rhs(Y,u,xi); stats['f']=stats.get('f',0)+1
            r=[base[i]+h*GA*f[i]-Y[i] for i in range(3)]
            d=solve(M,r); Y=[Y[i]+d[i] for i in range(3)]
            if max(abs(v) for v in d)<1e-12*(1+max(abs(v) for v in Y)): break
        k.append(rhs(Y,u,xi))
    raw=[h*sum((SA[4][j]-SBH[j])*k[j][i] for j in range(5)) for i in range(3)]
    return Y, solve(M,raw)
def shampine(x,h,u,xi):
    g=0.5; a21=2; a31=48/25; a32=6/25; c21=-8; c31=372/25; c32=12/5; c41=-112/125; c42=-54/125; c43=-2/5
    b=[19/9,1/2,25/108,125/108]; e=[17/54,7/36,0,125/108]
    J=jac(x,u,xi); M=[[ (1/(g*h) if i==j else 0)-J[i][j] for j in range(3)] for i in range(3)]
    f0=rhs(x,u,xi); g1=solve(M,f0)
    f1=rhs([x[i]+a21*g1[i] for i in range(3)],u,xi); g2=solve(M,[f1[i]+c21*g1[i]/h for i in range(3)])
    f2=rhs([x[i]+a31*g1[i]+a32*g2[i] for i in range(3)],u,xi); g3=solve(M,[f2[i]+(c31*g1[i]+c32*g2[i])/h for i in range(3)])
    g4=solve(M,[f2[i]+(c41*g1[i]+c42*g2[i]+c43*g3[i])/h for i in range(3)])
    stats['f']=stats.get('f',0)+3
    G4=[g1,g2,g3,g4]
    return [x[i]+sum(b[j]*G4[j][i] for j in range(4)) for i in range(3)], [sum(e[j]*G4[j][i] for j in range(4)) for i in range(3)]
def kform(co):
    gam,a,gm,b,bs=co
    def step(x,h,u,xi):
        s=len(b); J=jac(x,u,xi); M=mat(gam*h,J); K=[]
        for i in range(s):
            Y=[x[l]+sum(a[i][j]*K[j][l] for j in range(i)) for l in range(3)]
            f=rhs(Y,u,xi); stats['f']=stats.get('f',0)+1
            sg=[sum(gm[i][j]*K[j][l] for j in range(i)) for l in range(3)]
            Jsg=[sum(J[l][m]*sg[m] for m in range(3)) for l in range(3)]
            K.append(solve(M,[h*f[l]+h*Jsg[l] for l in range(3)]))
        return [x[l]+sum(b[j]*K[j][l] for j in range(s)) for l in range(3)], [sum((b[j]-bs[j])*K[j][l] for j in range(s)) for l in range(3)]
    return step
ROS34PW2=(4.3586652150845900e-1,
 [[0,0,0,0],[8.7173304301691801e-1,0,0,0],[8.4457060015369423e-1,-1.1299064236484185e-1,0,0],[0,0,1,0]],
 [[0,0,0,0],[-8.7173304301691801e-1,0,0,0],[-9.0338057013044082e-1,5.4180672388095326e-2,0,0],[2.4212380706095346e-1,-1.2232505839045147,5.4526025533510214e-1,0]],
 [2.4212380706095346e-1,-1.2232505839045147,1.5452602553351020,4.3586652150845900e-1],
 [3.7810903145819369e-1,-9.6042292212423178e-2,0.5,2.1793326075422950e-1])
def integrate(step,q,x0,u,xi,rtol=1e-4,atol=1e-6,t0=3000.0):
    times=[3000+300*i for i in range(1,11)]; x=x0[:]; t=t0
    # initial step
    f=rhs(x,u,xi); sc=[atol+rtol*abs(v) for v in x]
    d0=math.sqrt(sum((x[i]/sc[i])**2 for i in range(3))/3); d1=math.sqrt(sum((f[i]/sc[i])**2 for i in range(3))/3)
    span=3000; hh=1e-3*span if d0<1e-5 or d1<1e-5 else 0.01*d0/d1; hh=min(max(hh,1e-10*span),span)
    out=[]; steps=rej=0; lastrej=False; nxt=0
    while nxt<len(times):
        target=times[nxt]; rem=target-t
        lands= hh>=rem*(1-1e-12) or rem-hh<1e-3*hh
        hs=rem if lands else hh
        xn,er=step(x,hs,u,xi)
        e=math.sqrt(sum((er[i]/(atol+rtol*max(abs(x[i]),abs(xn[i]))))**2 for i in range(3))/3)
        if e<=1:
            steps+=1; x=xn; t=target if lands else t+hs
            if lands: out.append(x); nxt+=1
            fac=0.9*e**(-1/q) if e>0 else 5
            hh=max(hh,hs)*min(max(fac,0.2),1.0 if lastrej else 5.0); lastrej=False
        else:
            rej+=1; hh=hs*min(max(0.9*e**(-1/q),0.1),0.9); lastrej=True
    return out,steps,rej
designs={'nominal':[1e-5,4e-5],'D':[7.269656405423706e-05,2.0060976825199607e-05],'Ds':[5.445225901684893e-05,5.364071394897484e-05],'E':[2.226132393620483e-05,1e-4],'PAC':[5.9783425724295396e-06,1.2893691188132127e-05]}
random.seed(1)
def sample(sc):
    c=[random.gauss(0.95,0.05),random.gauss(0.8,0.05),random.gauss(0.95,0.05)]
    if sc==0: return [1,0]+c
    if sc==1: return [random.gauss(0.6,0.05),0]+c
    return [1,max(0.0,random.gauss(2e-3,1e-3))]+c
methods={'sdirk4':(sdirk,4),'shampine':(shampine,4),'ros34pw2':(kform(ROS34PW2),3)}
import sys
N=int(sys.argv[1]) if len(sys.argv)>1 else 4
for dn,u in designs.items():
    pts=[sample(s) for s in range(3) for _ in range(N)]
    res={m:[0,0,0.0,0] for m in methods}
    for xi in pts:
        x0=steady([1e-5,4e-5],xi)
        ref,_,_=integrate(sdirk,4,x0,u,xi,rtol=1e-10,atol=1e-12)
        for m,(st,q) in methods.items():
            stats['f']=0
            o,s,r=integrate(st,q,x0,u,xi)
            err=max(abs(o[i][j]-ref[i][j]) for i in range(10) for j in range(3))
            R=res[m]; R[0]+=s; R[1]+=r; R[2]=max(R[2],err); R[3]+=stats['f']
    print(dn)
    for m, R in res.items():
        print('  %-9s %5.1f steps %5.1f rejected  max error %.1e m  %6.1f f evaluations a run' % (m, R[0]/len(pts), R[1]/len(pts), R[2], R[3]/len(pts)))
