/**
 * Waiting and retrying when the server says "not now": 503 with
 * `Retry-After` while a dataset is still being ingested or when the server
 * already sends its maximum of concurrent streams (docs/api.md). Pure logic
 * with an injectable sleep, unit-tested in node.
 */

export interface RetryPolicy {
  /** Wait when the answer has no usable Retry-After, ms (doubled per attempt). */
  readonly baseMs: number;
  /** Upper bound of one wait, ms. */
  readonly maxWaitMs: number;
  /** Lower bound of one wait, ms (a Retry-After of 0 still waits this long). */
  readonly minWaitMs: number;
  /** Attempts in all, the first included (Infinity: until aborted). */
  readonly maxAttempts: number;
}

export const DEFAULT_RETRY: RetryPolicy = {
  baseMs: 1000,
  maxWaitMs: 30_000,
  minWaitMs: 250,
  maxAttempts: Infinity,
};

/**
 * `Retry-After` as milliseconds from `nowMs`: delay-seconds (RFC 9110) or an
 * HTTP-date. Null when absent or unreadable; never negative.
 */
export function parseRetryAfter(value: string | null | undefined, nowMs: number): number | null {
  if (value === null || value === undefined) return null;
  const v = value.trim();
  if (v === '') return null;
  if (/^\d+$/.test(v)) return Number(v) * 1000;
  // "1.5", "-1", "10s" are not delay-seconds; an HTTP-date names its day and month.
  if (!/^[A-Za-z]{3}, /.test(v)) return null;
  const t = Date.parse(v);
  if (!Number.isFinite(t)) return null;
  return Math.max(0, t - nowMs);
}

/**
 * The wait before attempt `attempt + 1` (attempt counts from 1): the
 * server's Retry-After when it gave one, else exponential backoff from
 * `baseMs`; clamped to [minWaitMs, maxWaitMs].
 */
export function retryDelayMs(
  retryAfter: string | null | undefined,
  attempt: number,
  nowMs: number,
  policy: RetryPolicy = DEFAULT_RETRY,
): number {
  const server = parseRetryAfter(retryAfter, nowMs);
  const backoff = policy.baseMs * 2 ** Math.max(0, Math.min(20, attempt - 1));
  const ms = server ?? backoff;
  return Math.min(policy.maxWaitMs, Math.max(policy.minWaitMs, ms));
}

/** What a retryable failure says about itself. */
export interface Retryable {
  /** HTTP status (503, 429). */
  readonly status: number;
  /** The Retry-After header, as sent. */
  readonly retryAfter: string | null;
  /** The server's message. */
  readonly reason: string;
}

/** One wait, as reported to the page. */
export interface RetryWait {
  readonly attempt: number;
  readonly delayMs: number;
  readonly status: number;
  readonly reason: string;
}

export interface RetryOptions {
  /** A failure worth retrying, or null to give up with it at once. */
  readonly retryable: (e: unknown) => Retryable | null;
  readonly signal?: AbortSignal;
  readonly policy?: RetryPolicy;
  readonly onWait?: (w: RetryWait) => void;
  /** Injectable for tests; must reject when the signal aborts. */
  readonly sleep?: (ms: number, signal?: AbortSignal) => Promise<void>;
  readonly now?: () => number;
}

export class AbortError extends Error {
  constructor() {
    super('aborted');
    this.name = 'AbortError';
  }
}

/** setTimeout as a promise that rejects with AbortError when `signal` aborts. */
export function abortableSleep(ms: number, signal?: AbortSignal): Promise<void> {
  return new Promise<void>((resolve, reject) => {
    if (signal?.aborted) {
      reject(new AbortError());
      return;
    }
    const onAbort = (): void => {
      clearTimeout(t);
      reject(new AbortError());
    };
    const t = setTimeout(() => {
      signal?.removeEventListener('abort', onAbort);
      resolve();
    }, ms);
    signal?.addEventListener('abort', onAbort, { once: true });
  });
}

/**
 * Runs `fn` until it succeeds, fails with something not retryable, runs out
 * of attempts (the last failure is thrown) or `signal` aborts (AbortError).
 */
export async function withRetry<T>(fn: (attempt: number) => Promise<T>, opts: RetryOptions): Promise<T> {
  const policy = opts.policy ?? DEFAULT_RETRY;
  const sleep = opts.sleep ?? abortableSleep;
  const now = opts.now ?? (() => Date.now());
  for (let attempt = 1; ; attempt++) {
    if (opts.signal?.aborted) throw new AbortError();
    try {
      return await fn(attempt);
    } catch (e) {
      if (opts.signal?.aborted) throw new AbortError();
      const r = opts.retryable(e);
      if (!r || attempt >= policy.maxAttempts) throw e;
      const delayMs = retryDelayMs(r.retryAfter, attempt, now(), policy);
      opts.onWait?.({ attempt, delayMs, status: r.status, reason: r.reason });
      await sleep(delayMs, opts.signal);
    }
  }
}
