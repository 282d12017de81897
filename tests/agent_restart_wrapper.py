"""Stand-in for agent_node in test_graph_episode: runs the real agent, kills it (SIGKILL, no
clean shutdown) right after it logs that the arm finished its first box, and starts a fresh one
with the same arguments, which must pick the episode up from the latched queue and the next
depth image. SIGINT/SIGTERM from the supervisor are passed on to the running agent.

usage: agent_restart_wrapper.py AGENT_EXECUTABLE [ARGS...]
"""

import signal
import subprocess
import sys

command = sys.argv[1:]
child = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, bufsize=1)


def stop(signum, _frame):
    child.send_signal(signum)
    try:
        child.wait(timeout=8)
    except subprocess.TimeoutExpired:
        child.kill()
    sys.exit(0)


signal.signal(signal.SIGINT, stop)
signal.signal(signal.SIGTERM, stop)
for line in child.stderr:
    sys.stderr.write(line)
    if 'arm done' in line:
        break
child.kill()
child.wait()
print('restart: killed the agent after its first box, starting a new one', file=sys.stderr,
      flush=True)
child = subprocess.Popen(command)
sys.exit(child.wait())
