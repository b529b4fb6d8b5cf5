// The simulations of a step in words, with the time left: "2 of 10 done · 2 simulating · 6 queued ·
// about 40 s left". A candidate's time is the mean of the step's finished ones, else the server's
// measure of its last simulations (GET current's progress.seconds_per_candidate); the queue is then
// played out on the server's workers, as server/labeling/views.py remaining_seconds does.

/** Seconds until the running and queued candidates are done. */
export function remainingSeconds(perCandidate, runningElapsed, nQueued, workers) {
  const freeAt = runningElapsed.map((s) => Math.max(perCandidate - s, 0));
  while (freeAt.length < workers) freeAt.push(0);
  for (let i = 0; i < nQueued; i++) {
    freeAt.sort((a, b) => a - b);
    freeAt[0] += perCandidate;
  }
  return Math.max(...freeAt);
}

function duration(seconds) {
  if (seconds < 60) return `${Math.max(1, Math.round(seconds))} s`;
  return `${Math.floor(seconds / 60)} min ${Math.round(seconds % 60)} s`;
}

/** ``candidates``: the page's normalized rows (status, simSeconds, runningSince in performance.now()
 * ms); ``progress``: GET current's. "" when nothing is queued or running. */
export function progressText(candidates, progress, now = performance.now()) {
  const count = (status) => candidates.filter((c) => c.status === status).length;
  const [queued, running, done, failed] = ["queued", "running", "done", "error"].map(count);
  if (!queued && !running) return "";
  const times = candidates.filter((c) => c.status === "done" && c.simSeconds).map((c) => c.simSeconds);
  const per = times.length ? times.reduce((a, b) => a + b, 0) / times.length : progress?.seconds_per_candidate ?? null;
  const elapsed = candidates.filter((c) => c.status === "running").map((c) => (now - (c.runningSince ?? now)) / 1000);
  const parts = [`${done} of ${queued + running + done + failed} done`];
  if (running) parts.push(`${running} simulating`);
  if (queued) parts.push(`${queued} queued`);
  if (failed) parts.push(`${failed} failed`);
  if (per === null) parts.push("estimating the time left…");
  else {
    const left = remainingSeconds(per, elapsed, queued, Math.max(1, progress?.workers ?? 1));
    parts.push(left > 0.5 ? `about ${duration(left)} left` : "finishing…");
  }
  return parts.join(" · ");
}
