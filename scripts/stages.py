import json,sys,statistics,os
d=sys.argv[1]
order=["vqvae-upper","vqvae-lower","diffusion-upper","diffusion-lower","decoder","finetune","refiner","baseline"]
tot=0
print("| stage | steps × batch | windows seen | wall time | windows/s (median) |\n|---|---|---|---|---|")
for s in order:
    p=f"{d}/{s}.done.json"
    if not os.path.exists(p): continue
    j=json.load(open(p)); sc=j["schedule"]
    rates=[float(l.split(",")[3]) for l in open(f"{d}/{s}.csv").readlines()[1:]]
    n=sc["epochs"]*sc["steps_per_epoch"]; b=sc["batch"]
    unit="frames" if s=="refiner" else "windows"
    tot+=j["seconds_this_run"]
    print(f"| {s} | {n} × {b} | {n*b/1000:.0f} k{' frames' if s=='refiner' else ''} | {j['seconds_this_run']/60:.1f} min | {statistics.median(rates):.0f}{' frames/s' if s=='refiner' else ''} |")
print(f"| **all** | | | **{tot/60:.1f} min** | |")
