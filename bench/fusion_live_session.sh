#!/bin/bash
# one live session: up, record, a fixed sequence of operator moves with pauses, down
V=${VENV:-$(cd "$(dirname "$0")/.." && pwd)/.venv}/bin
ID=${1:-fz2c}; PORT=${2:-27463}; OUT=${3:-live.mcap}
A="--robot-id $ID --port $PORT --time-scale 10"
$V/pneurob-supervisor up $A > up-$ID.log 2>&1 &
for i in $(seq 60); do grep -q "pneurob up:" up-$ID.log && break; sleep 0.5; done
$V/pneurob record $OUT --duration 75 $A > rec-$ID.log 2>&1 &
REC=$!
sleep 4
mv() { $V/pneurob move $1 --count ${2:-1} $A >> moves-$ID.log 2>&1; sleep ${3:-3}; }
mv forward 2; mv left; mv forward; mv right; mv forward 1 5
mv left 3 5
mv left 4 5
mv right 7 4
mv backward 2 4
mv right 2 4
wait $REC
$V/pneurob-supervisor down $A > down-$ID.log 2>&1
