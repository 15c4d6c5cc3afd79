#!/usr/bin/env python3
"""Classifies the lift-outs of a sink_probe batch run with SINK_CORR=1 SINK_EVENTS=1
SINK_VERBOSE=1 (its stderr): groups, depth distribution; with group names, the
samples of each group (docs/experiments/sinking.md)."""
import sys, json, re, collections
err = sys.argv[1]
stats = {}
corrs = []
for line in open(err):
    if line.startswith('{'):
        st = json.loads(line); stats[st['id']] = st
    elif line.startswith('CORR'):
        t = line.split()
        d = {}
        i = 1
        while i < len(t):
            k = t[i]; v = t[i+1]
            if k == '|v|': k='v'
            if k == '|w|': k='w'
            d[k] = v; i += 2
        for k in list(d):
            if d[k] in ('true','false'): d[k] = d[k]=='true'
            else:
                try: d[k] = float(d[k])
                except: pass
        corrs.append(d)
# keep the stored world only
stored = [c for c in corrs if c['sample'] in stats and stats[c['sample']]['made'] and c['world'] == stats[c['sample']]['rejected']+1]
print('corrections in stored draws', len(stored), 'samples', len({c['sample'] for c in stored}))
def group(c):
    if c['blade'] or c['blade_near']: return 'a blade'
    if c['w'] * c['r'] * (1/120) > 2.0 or c['w'] > 8: return 'b spinning'
    if c['mass'] < 0.002 or c['npts'] <= 5: return 'c sliver'
    if c['v'] < 0.05 and c['depth'] < 1.1: return 'd creep <1.1mm'
    if c['v'] < 0.05: return 'd2 slow >1.1mm'
    return 'e moving other'
# group per sample: by its first (worst?) correction
bys = collections.defaultdict(list)
for c in stored: bys[c['sample']].append(c)
gc = collections.Counter(); gcor = collections.Counter(); gdeep = collections.defaultdict(float)
order = ['a blade','b spinning','c sliver','e moving other','d2 slow >1.1mm','d creep <1.1mm']
for s, cs in bys.items():
    gs = {group(c) for c in cs}
    g = min(gs, key=order.index)
    gc[g] += 1
for c in stored:
    g = group(c); gcor[g]+=1; gdeep[g] = max(gdeep[g], c['depth'])
print('group | samples (by most severe group) | corrections | deepest')
for g in order: print(g, gc[g], gcor[g], round(gdeep[g],2))
# depth distribution
bins = [1.0005,1.001,1.01,1.05,1.1,1.2,1.5,2,3,5,100]
h = collections.Counter()
for c in stored:
    for b in bins:
        if c['depth'] <= b: h[b]+=1; break
print('depth hist (<= bin mm):', [(b,h[b]) for b in bins])
# samples whose every correction < X
for X in (1.001, 1.01, 1.05, 1.1, 1.2, 1.5):
    print('samples with a correction deeper than', X, len({c['sample'] for c in stored if c['depth']>X}))
if len(sys.argv) > 2:
    for g in sys.argv[2:]:
        print('==', g)
        for s, cs in sorted(bys.items()):
            gs = {group(c) for c in cs}
            if min(gs, key=order.index) == g:
                c = max(cs, key=lambda c: c['depth'])
                print(s, len(cs), 'deepest', c['depth'], 'age', c['age'], 'v', c['v'], 'w', c['w'], 'wrdt', c['wrdt'], 'mass', c['mass'], 'npts', c['npts'], 'inert', c['inertia'], 'solid', c['blade_solid'], 'bv', c['blade_v'], 'nb', c['neighbours'])
