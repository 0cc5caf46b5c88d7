import { App } from './app';

const app = new App();
// A handle for debugging and the e2e harness (read-only use).
(window as unknown as { volstream: App }).volstream = app;
