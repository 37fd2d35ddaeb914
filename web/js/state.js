/* The page's state, shared by its modules (one object, no framework). */
export const ACTIVE_STATES = new Set(["created", "running"]);

export const app = {
  health: null,        // GET /api/health
  presets: [],
  schema: null,        // the run config's JSON schema
  run: null,           // the followed run's last status
  runConfig: null,     // its config (GET /api/runs/{id})
  events: [],
  posting: false,
  stopping: null,      // id of the run a Stop or Emergency stop was sent to, until it ends
  freshRecording: null,
  alarms: null,        // GET /api/alarms: the station's latch
  plan: null,          // POST /api/config/plan of the form: limits, stop plan, watchdog before a run
  campaign: {          // the Campaigns tab (campaigns.js)
    followed: null,    // the campaign status on the progress card
    built: {spec: {}, workers: null, problems: []},   // the spec the form makes (campaign-spec.js buildSpec)
    posting: false,    // a POST /api/campaigns under way
    stopping: false,   // a stop sent to the followed campaign, until it answers
    reportShown: null, // id of the campaign whose report is on the page
    listed: null,      // the ids of the last list, null before the first
  },
};

export function isActive() {
  return Boolean(app.run && ACTIVE_STATES.has(app.run.state));
}
