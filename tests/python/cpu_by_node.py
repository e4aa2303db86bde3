"""CPU of each eyegate process, % of one core, over SECONDS: `python3 cpu_by_node.py 20`.

Reads utime+stime from /proc at the start and the end; a node is named by its `--name`.
The figures of BENCHMARKS.md marked "the /proc sampler" come from it.
"""
import os
import sys
import time

names=['router','eyegate','camera','detector','watchdog','solver','arbiter','beamsim','recorder','monitor']
def snap():
    out={}
    for pid in os.listdir('/proc'):
        if not pid.isdigit(): continue
        try:
            stat=open(f'/proc/{pid}/stat').read()
            comm=stat[stat.index('(')+1:stat.rindex(')')]
            if comm not in names: continue
            f=stat[stat.rindex(')')+2:].split()
            cmd=open(f'/proc/{pid}/cmdline').read().split('\0')
            label=comm
            if '--name' in cmd: label=cmd[cmd.index('--name')+1]
            out[pid]=(label,int(f[11])+int(f[12]))
        except Exception: pass
    return out
d=float(sys.argv[1])
a=snap(); t0=time.time(); time.sleep(d); b=snap(); dt=time.time()-t0
hz=os.sysconf('SC_CLK_TCK'); tot=0; rows=[]
for pid,(label,t) in b.items():
    if pid in a:
        c=(t-a[pid][1])/hz/dt*100; tot+=c; rows.append((c,label))
for c,l in sorted(rows,reverse=True): print(f'{l:16s} {c:6.1f}')
print(f'total {tot:.1f}')
