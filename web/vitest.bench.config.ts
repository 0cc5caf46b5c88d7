import { defineConfig } from 'vitest/config';

/**
 * `npm run bench:web`: the web client timings (e2e/web_timing.test.ts), and
 * decode workers timed per volume by `make bench` (e2e/decode_workers.test.ts):
 * not part of the tests.
 */
export default defineConfig({
  test: {
    include: ['e2e/web_timing.test.ts', 'e2e/decode_workers.test.ts'],
    environment: 'node',
    testTimeout: 3_600_000,
    hookTimeout: 180_000,
    fileParallelism: false,
    maxWorkers: 1,
  },
});
