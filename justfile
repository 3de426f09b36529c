# mason tasks. Run `tools/setup.sh` once (the README's commands do), then `just <task>`.
set shell := ["bash", "-uc"]

py := ".venv/bin/python"
# every command of tools/cli.py's table, run from this checkout
mason := py + " -m tools.cli"
config := "shared/config/demo.toml"

# list the tasks
default:
    @just --list

# launch every service, build the default wall (2 courses x 4 bricks, running bond) in lockstep, record it, convert it for Rerun, print the report
demo *ARGS:
    {{mason}} wall {{ARGS}}

# launch every service, run the pick-and-place motion demo, record it, convert it for Rerun, print the summary
motion *ARGS:
    {{mason}} demo --config {{config}} {{ARGS}}

# run the whole test suite (every test, the `processes` ones too)
test *ARGS:
    {{py}} -m pytest {{ARGS}}

# the fast tier: the tests that start no process (services, router, Rerun, Chromium, `python -m`) and are not slow; one that starts a process fails, named
test-fast *ARGS:
    {{py}} -m pytest -m "not processes and not slow" {{ARGS}}

# start the services of a launch file (default shared/config/demo.toml; --secure: secure mode, certificates made on first use); Ctrl-C stops them with the recording finished
up *ARGS:
    {{mason}} up {{ARGS}}

# one service in this terminal (start the router first when starting them one by one)
router config=config:
    {{mason}} router --config {{config}}
sim config=config:
    {{mason}} sim --config {{config}}
controller config=config:
    {{mason}} controller --config {{config}}
planner config=config:
    {{mason}} planner --config {{config}}
recorder config=config:
    {{mason}} recorder --config {{config}}
state_publisher config=config:
    {{mason}} state_publisher --config {{config}}
servo_bridge config="shared/config/hardware.toml":
    {{mason}} servo_bridge --config {{config}}
base config="shared/config/mobile.toml":
    {{mason}} base --config {{config}}

# send a motion goal to the running planner, e.g. `just goal --sequence demo`
goal *ARGS:
    {{mason}} goal --config {{config}} {{ARGS}}

# engage the emergency stop of the running system (`just estop --reset` releases it)
estop *ARGS:
    {{mason}} estop --config {{config}} {{ARGS}}

# turn a recording into a Rerun .rrd next to it (opens the viewer where there is a display)
replay FILE *ARGS:
    {{mason}} replay {{FILE}} {{ARGS}}

# topics, counts, rates and attachments of a recording
info FILE:
    {{mason}} info {{FILE}}

# run every benchmark but the soak (just soak); writes bench/results.json and docs/benchmarks.md (--quick: a few seconds each, the soak too)
bench *ARGS:
    {{mason}} bench {{ARGS}}

# where a lockstep step goes: py-spy on the sim, controller and recorder at once (--duration S, --rate HZ, --out DIR); flame graphs, folded stacks and summary.md into bench/tmp/profile/
profile-loop *ARGS:
    {{mason}} profile-loop {{ARGS}}

# the thesis's Table 6 experiment: energy-optimal moves for tf = 1 ... 5 s; writes docs/energy/table.md and figures
energy-sweep *ARGS:
    {{mason}} energy-sweep --config {{config}} {{ARGS}}

# rewrite an unfinished recording (no footer: recorder killed, power cut) into a complete one
recover FILE *ARGS:
    {{mason}} recover {{FILE}} {{ARGS}}

# re-publish a recording on the bus, e.g. `just play FILE --topics joint_states --rate 2`
play FILE *ARGS:
    {{mason}} play {{FILE}} --config {{config}} {{ARGS}}

# compare two recordings per topic and field; `just diff A --resim` re-runs A and compares
diff A *ARGS:
    {{mason}} diff {{A}} {{ARGS}}

# build a wall in simulation and print its report (default: shared/config/wall.toml; --wall FILE, --in-process, --profile)
wall *ARGS:
    {{mason}} wall {{ARGS}}

# screenshots of a recording in Rerun's web viewer (headless Chromium) at sim times, checked, next to it: `just shots FILE --at 5 20 40`
shots FILE *ARGS:
    {{mason}} shots {{FILE}} {{ARGS}}

# the running system live in Rerun (a viewer where there is a display, else the web viewer)
view *ARGS:
    {{mason}} view --config {{config}} {{ARGS}}

# a test CA and one certificate + key per identity (router, sim, controller, planner, recorder, servo_bridge, tools, stranger) into certs/ (--dir, --router-host NAME)
certs *ARGS:
    {{mason}} certs {{ARGS}}

# the motion demo in secure mode (TLS, one certificate per service, the router's access control); run `just certs` first
motion-secure *ARGS:
    {{mason}} demo --config shared/config/secure.toml {{ARGS}}

# the thesis's chapter 6 experiment over the bus: each control law and gain preset, with and without a 50 g payload the model lacks; writes docs/control/report.md and figures (--quick: two short cases)
compare-controllers *ARGS:
    {{mason}} compare-controllers --config {{config}} {{ARGS}}

# the arm in the loop: planner -> controller (position output) -> servo bridge -> a virtual AX-12A chain on a pty, in real time, recorded and converted for Rerun; the real arm: set servo_bridge.port in shared/config/hardware.toml
demo-hardware *ARGS:
    {{mason}} demo --config shared/config/hardware.toml {{ARGS}}

# the 10-minute real-time soak (memory per service, late ticks, dropped messages, the recording checked); writes bench/soak.json and docs/soak.md
soak *ARGS:
    {{mason}} bench --only soak --out bench/soak.json --doc docs/soak.md {{ARGS}}

# faults while the arm works: the motion demo and a wall in real time under a seeded schedule of kill -9, SIGSTOP and link cuts; checks limits, goals, the recording's coverage and validity (--minutes N --seed S; --no-netns without a network-namespace host)
chaos *ARGS:
    {{mason}} chaos {{ARGS}}

# the controller's model against a different arm: the sim's masses, inertias, friction, armature, backlash, an unknown brick, torque limit, delay and encoder grid perturbed; the chapter-6 move, the planner's energy and the wall; writes docs/robustness.md, docs/robustness/*.png, bench/robustness.json (--quick: two cases, short)
robustness *ARGS:
    {{mason}} robustness {{ARGS}}

# a virtual chain of the Reactor's servos on a pseudo-terminal, faults typed on stdin (docs/hardware.md)
virtual-servos *ARGS:
    {{mason}} virtual-servos {{ARGS}}

# read the servos at a known pose and work out the servo map's offsets (docs/hardware.md)
calibrate *ARGS:
    {{mason}} calibrate --config shared/config/hardware.toml {{ARGS}}

# the README's tables and docs/architecture.md's diagrams made anew from shared/nodes.py and shared/topics.py
tables:
    {{mason}} tables

# the base localised from LDS-01 scans against the site map, over 200 seeded stations near a 3-course wall; writes docs/localisation/study.json and study.png, quoted by docs/localisation.md
localise-study *ARGS:
    {{mason}} localise-study {{ARGS}}

# the base stations a wall on a site needs, their order and the drive between them, e.g. `just stations --wall shared/config/long_wall.toml --png top.png`
stations *ARGS:
    {{mason}} stations {{ARGS}}
