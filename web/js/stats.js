// Fixed-size ring of per-frame timings (ms); summaries allocate, `add` does not.

export class WorkMeter {
  constructor(capacity = 2048) {
    this.buf = new Float64Array(capacity);
    this.n = 0; // total samples ever added
  }

  add(ms) {
    this.buf[this.n % this.buf.length] = ms;
    this.n++;
  }

  reset() {
    this.n = 0;
  }

  /** {count, median, p99, max, mean} over the samples kept (ms). */
  summary() {
    const k = Math.min(this.n, this.buf.length);
    if (k === 0) return { count: 0, median: NaN, p99: NaN, max: NaN, mean: NaN };
    const a = Array.from(this.buf.subarray(0, k)).sort((x, y) => x - y);
    const q = (p) => a[Math.min(k - 1, Math.floor(p * (k - 1) + 0.5))];
    let sum = 0;
    for (const v of a) sum += v;
    return { count: k, median: q(0.5), p99: q(0.99), max: a[k - 1], mean: sum / k };
  }
}
