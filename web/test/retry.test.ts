import { afterEach, describe, expect, it, vi } from 'vitest';
import {
  AbortError,
  DEFAULT_RETRY,
  abortableSleep,
  parseRetryAfter,
  retryDelayMs,
  withRetry,
  type RetryWait,
} from '../src/base/retry';
import { HttpSource, ServerError, retryableServerError } from '../src/backend/http_source';

const NOW = Date.parse('2025-01-01T12:00:00Z');

describe('Retry-After', () => {
  it('reads delay-seconds and HTTP-dates', () => {
    expect(parseRetryAfter('3', NOW)).toBe(3000);
    expect(parseRetryAfter(' 0 ', NOW)).toBe(0);
    expect(parseRetryAfter('Wed, 01 Jan 2025 12:00:05 GMT', NOW)).toBe(5000);
    // A date in the past means "now".
    expect(parseRetryAfter('Wed, 01 Jan 2025 11:00:00 GMT', NOW)).toBe(0);
  });

  it('ignores what it cannot read', () => {
    for (const v of [null, undefined, '', '1.5', '-1', '10s', 'soon'])
      expect(parseRetryAfter(v, NOW)).toBeNull();
  });

  it('waits what the server asks, within bounds, else backs off exponentially', () => {
    expect(retryDelayMs('2', 1, NOW)).toBe(2000);
    expect(retryDelayMs('2', 7, NOW)).toBe(2000); // the server's word wins over the attempt count
    expect(retryDelayMs('0', 1, NOW)).toBe(DEFAULT_RETRY.minWaitMs);
    expect(retryDelayMs('3600', 1, NOW)).toBe(DEFAULT_RETRY.maxWaitMs);
    expect([1, 2, 3, 4].map((a) => retryDelayMs(null, a, NOW))).toEqual([1000, 2000, 4000, 8000]);
    expect(retryDelayMs(null, 40, NOW)).toBe(DEFAULT_RETRY.maxWaitMs);
    expect(retryDelayMs('x', 2, NOW)).toBe(2000);
  });
});

const busy = (retryAfter: string | null = '1'): ServerError =>
  new ServerError(
    'streaming: HTTP 503',
    503,
    retryAfter,
    'too many concurrent streams (limit 1); retry shortly',
  );

describe('withRetry', () => {
  it('retries 503s, reports each wait, then returns the answer', async () => {
    const waits: RetryWait[] = [];
    const slept: number[] = [];
    let calls = 0;
    const v = await withRetry(
      (attempt) => {
        calls++;
        expect(attempt).toBe(calls);
        if (calls < 3) return Promise.reject(busy(calls === 1 ? '1' : '2'));
        return Promise.resolve('body');
      },
      {
        retryable: retryableServerError,
        onWait: (w) => waits.push(w),
        sleep: (ms) => {
          slept.push(ms);
          return Promise.resolve();
        },
        now: () => NOW,
      },
    );
    expect(v).toBe('body');
    expect(calls).toBe(3);
    expect(slept).toEqual([1000, 2000]);
    expect(waits.map((w) => [w.attempt, w.status, w.delayMs])).toEqual([
      [1, 503, 1000],
      [2, 503, 2000],
    ]);
    expect(waits[0]!.reason).toMatch(/too many concurrent streams/);
  });

  it('gives up at once on other errors, and after maxAttempts on 503', async () => {
    const notFound = new ServerError('HTTP 404', 404);
    await expect(
      withRetry(() => Promise.reject(notFound), {
        retryable: retryableServerError,
        sleep: () => Promise.resolve(),
      }),
    ).rejects.toBe(notFound);
    let calls = 0;
    const last = busy();
    await expect(
      withRetry(
        () => {
          calls++;
          return Promise.reject(last);
        },
        {
          retryable: retryableServerError,
          sleep: () => Promise.resolve(),
          policy: { ...DEFAULT_RETRY, maxAttempts: 4 },
        },
      ),
    ).rejects.toBe(last);
    expect(calls).toBe(4);
  });

  it('stops waiting when aborted', async () => {
    const ctl = new AbortController();
    let calls = 0;
    const p = withRetry(
      () => {
        calls++;
        return Promise.reject(busy('30'));
      },
      { retryable: retryableServerError, signal: ctl.signal, onWait: () => setTimeout(() => ctl.abort(), 5) },
    );
    await expect(p).rejects.toBeInstanceOf(AbortError);
    expect(calls).toBe(1);
  });

  it('abortableSleep resolves after its time and rejects on abort', async () => {
    await expect(abortableSleep(1)).resolves.toBeUndefined();
    const ctl = new AbortController();
    ctl.abort();
    await expect(abortableSleep(1000, ctl.signal)).rejects.toBeInstanceOf(AbortError);
  });
});

describe('HttpSource with an access token', () => {
  afterEach(() => vi.unstubAllGlobals());

  it('sends it as a bearer header with every request', async () => {
    const seen: (string | null)[] = [];
    vi.stubGlobal(
      'fetch',
      vi.fn((_url: string, init?: RequestInit) => {
        seen.push(new Headers(init?.headers).get('authorization'));
        return Promise.resolve(new Response('[]', { status: 200 }));
      }),
    );
    await new HttpSource('/api', 'tok-0123456789abcdef').listDatasets();
    await new HttpSource('/api').listDatasets();
    expect(seen).toEqual(['Bearer tok-0123456789abcdef', null]);
  });
});

describe('HttpSource on 503', () => {
  afterEach(() => vi.unstubAllGlobals());

  it('keeps Retry-After and the server message, and is retryable', async () => {
    vi.stubGlobal(
      'fetch',
      vi.fn(() =>
        Promise.resolve(
          new Response(JSON.stringify({ error: 'dataset "x" is being ingested (42%)' }), {
            status: 503,
            statusText: 'Service Unavailable',
            headers: { 'retry-after': '2', 'content-type': 'application/json' },
          }),
        ),
      ),
    );
    const e = await new HttpSource('/api').manifest('x').catch((err: unknown) => err);
    expect(e).toBeInstanceOf(ServerError);
    const se = e as ServerError;
    expect(se.status).toBe(503);
    expect(se.retryAfter).toBe('2');
    expect(se.message).toMatch(/HTTP 503 .*being ingested \(42%\)/);
    expect(retryableServerError(se)).toEqual({
      status: 503,
      retryAfter: '2',
      reason: 'dataset "x" is being ingested (42%)',
    });
    expect(retryableServerError(new ServerError('x', 500))).toBeNull();
    expect(retryableServerError(new Error('x'))).toBeNull();
  });
});
