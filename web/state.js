// @ts-check
// The console's state, shared by its modules, and its constants.

export const RATE_HZ = 10;
export const STALE_TELEMETRY_MS = 1000; // the robot sends at 50 Hz; a second without a sample is stale
export const STALE_SOCKET_MS = 2000; // the station sends the link's state twice a second
export const PLOT_POINTS = 3600; // one hour at 1 Hz over time
export const BIN_M = 0.5; // over chainage

export const st = {
  me: null,
  link: null, // the last `link` message
  linkAt: 0, // when it came (page clock, ms)
  telemetry: null,
  control: null,
  lease: null,
  socket: null,
  socketOpen: false,
  retries: 0,
  pipelines: [],
  missions: [],
  run: null, // the run in progress (row), if any
  runMission: null, // its mission
  events: [],
  /** @type {any[]} */
  observations: [], // the run's, by chainage
  /** @type {Set<string>} */
  eventKeys: new Set(),
  lastEventMs: 0,
  stationMs: 0, // the station's clock (UNIX ms) in its latest message
  stationMsAt: 0, // and when that message came (performance.now())
  plots: [],
  series: { t: [], speed: [], tension: [], margin: [] },
  byChainage: new Map(), // out (into the main), by chainage bin
  byChainageBack: new Map(), // back (towards the entrance)
  plotDir: "out",
  lastPlotAt: 0,
  marginTrend: [],
  /** @type {any} */
  coverage: null, // the run's coverage from the station ({run_id, bins, gaps, …})
};
