// Native per-env trainer for iql_torch: the same numbers as the pure-torch TorchLoop.
//
// Each env is trained on its own (no lockstep), with its Q-table in cache, from the state
// it was left in (Q, the int64 state row of ST_* columns, the last octile) up to a given
// episode (a chunk: the state goes back to Python in between, for progress and checkpoints),
// following tests/reference.py step for step. Randomness is the library's counter-based
// hash (core/rng.py) keyed by the env's own step counter, so the result of an env does
// not depend on the batch, on the thread count or on the order envs are run in.
//
// Float32 arithmetic is op-by-op IEEE (build with -ffp-contract=off -fno-fast-math), in
// the same operation order as the torch code:
//   reward   = ((diag ? p_diag : p_straight) + p_bump * bumped) + p_goal * reached
//   shaped   = (reward + gamma * (reached ? 0 : phi[s'])) - phi[s]   (AlgoConfig.shaping: learner.shape)
//   target   = r + gamma * max_legal Q(s')        (r + 0 at the goal)
//   Q(s, a) += alpha * (target - Q(s, a))
//   Watkins traces (Q-learning, trace window L > 0): d = alpha * (target - Q(s, a)) as above,
//   then Q(s_i, a_i) = Q(s_i, a_i) + d * w[age_i] for every live older entry (core/traces.py)
//   epsilon schedules in double, cast to float; Expected-SARSA expectation in double.
// Planning (core/planning.py): after each real update, planning_steps Q-learning backups
// on the env's learned model (Dyna-Q: a uniform visited pair; prioritized sweeping: a
// binary heap with lazy deletion keyed (priority desc, index asc) over the dense
// priority table, so it pops what torch's argmax picks).
//
// Everything shared with Python -- packed columns (AI_*, AF_*, ST_*, RW_*, RL_*), enums (UPDATE_*,
// PLANNER_*, SCHEDULE_*, RULE_KIND_*, LANE_*), constants and the op's tensor groups -- comes from
// iql_layout.h, generated from iql_torch/train/native/layout.py into the build folder.
//
// The per-env loop (EnvLoop) mirrors the torch loop (iql_torch/train/loop.py): reset (the
// episode start), step (select, apply_pending, transition, observe, plan, track) and book
// (the reverse sweep, the stop rule, the metrics).
//
// Registered as torch.ops.iql_torch_native.train(problem, algos, run, settings) (see
// iql_torch/train/native/__init__.py): three dicts of tensors and one of ints, each checked
// against layout's TensorSpecs by name, dtype and shape.

#include <ATen/Parallel.h>
#include <ATen/core/Dict.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <string>
#include <tuple>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "iql_layout.h"

namespace {

using namespace layout;

constexpr int CACHED_LANES = LANE_START + 1;  // the lanes of a step's draws, keyed once per counter >> 32

inline uint64_t mix32(uint64_t x) {
  x ^= x >> 16;
  x = (x * RNG_MUL) & RNG_M32;
  x ^= x >> 16;
  x = (x * RNG_MUL) & RNG_M32;
  return x ^ (x >> 16);
}

// uniform(seed, counter, lane) of core/rng.py for one env.
struct Rng {
  uint64_t seed32;
  int64_t hi = -1;
  uint64_t k[CACHED_LANES];

  explicit Rng(int64_t seed) : seed32(static_cast<uint64_t>((seed ^ (seed >> 32)) & static_cast<int64_t>(RNG_M32))) {}

  inline float operator()(int64_t counter, int lane) {
    const int64_t h_hi = counter >> 32;
    if (h_hi != hi) {
      hi = h_hi;
      for (int l = 0; l < CACHED_LANES; ++l)
        k[l] = mix32(static_cast<uint64_t>((h_hi + static_cast<int64_t>(l + 1) * RNG_GOLD) &
                                           static_cast<int64_t>(RNG_M32)));
    }
    uint64_t h = mix32((static_cast<uint64_t>(counter) & RNG_M32) ^ k[lane]);
    h = mix32(h ^ seed32);
    return static_cast<float>(static_cast<int64_t>(h >> 8)) * (1.0f / 16777216.0f);
  }
};

inline int popc(uint32_t m) { return __builtin_popcount(m); }
inline int ctz(uint32_t m) { return __builtin_ctz(m); }

// choose_index: the int(float(u) * float(n))-th set bit (clamped to n - 1), n > 0.
inline int choose_bit(uint32_t mask, float u) {
  const int n = popc(mask);
  int64_t k = static_cast<int64_t>(u * static_cast<float>(n));
  if (k > n - 1) k = n - 1;
  while (k-- > 0) mask &= mask - 1;
  return ctz(mask);
}

constexpr float NEG_INF = -std::numeric_limits<float>::infinity();

// The per-env working Q-table holds -inf in the illegal slots of every cell that has a
// legal move (those slots are never updated: greedy, random and heuristic actions are all
// legal there), so the masked argmax / max of torch (masked_fill(-inf), then argmax with
// the lowest index on ties / amax) are plain ones here. The slots are restored at the end.

// argmax over A (4 or 8) values, ties to the lowest index (-0.0 == +0.0, as in torch),
// and the max itself, from one reduction.
template <int A>
inline int argmax_max_row(const float* q, float& mx) {
#if defined(__SSE2__)
  if constexpr (A == 8) {
    const __m128 lo = _mm_loadu_ps(q), hi = _mm_loadu_ps(q + 4);
    __m128 m = _mm_max_ps(lo, hi);
    m = _mm_max_ps(m, _mm_shuffle_ps(m, m, _MM_SHUFFLE(2, 3, 0, 1)));
    m = _mm_max_ps(m, _mm_shuffle_ps(m, m, _MM_SHUFFLE(1, 0, 3, 2)));
    mx = _mm_cvtss_f32(m);
    const int bits = _mm_movemask_ps(_mm_cmpeq_ps(lo, m)) | (_mm_movemask_ps(_mm_cmpeq_ps(hi, m)) << 4);
    return ctz(static_cast<uint32_t>(bits));
  } else if constexpr (A == 4) {
    const __m128 v = _mm_loadu_ps(q);
    __m128 m = _mm_max_ps(v, _mm_shuffle_ps(v, v, _MM_SHUFFLE(2, 3, 0, 1)));
    m = _mm_max_ps(m, _mm_shuffle_ps(m, m, _MM_SHUFFLE(1, 0, 3, 2)));
    mx = _mm_cvtss_f32(m);
    return ctz(static_cast<uint32_t>(_mm_movemask_ps(_mm_cmpeq_ps(v, m))));
  }
#endif
  int best = 0;
  for (int a = 1; a < A; ++a)
    if (q[a] > q[best]) best = a;
  mx = q[best];
  return best;
}

// argmax alone (the unused max is optimised away).
template <int A>
inline int argmax_row(const float* q) {
  float mx;
  return argmax_max_row<A>(q, mx);
}

// max over A values.
template <int A>
inline float max_row(const float* q) {
#if defined(__SSE2__)
  if constexpr (A == 8) {
    __m128 m = _mm_max_ps(_mm_loadu_ps(q), _mm_loadu_ps(q + 4));
    m = _mm_max_ps(m, _mm_shuffle_ps(m, m, _MM_SHUFFLE(2, 3, 0, 1)));
    m = _mm_max_ps(m, _mm_shuffle_ps(m, m, _MM_SHUFFLE(1, 0, 3, 2)));
    return _mm_cvtss_f32(m);
  } else if constexpr (A == 4) {
    const __m128 v = _mm_loadu_ps(q);
    __m128 m = _mm_max_ps(v, _mm_shuffle_ps(v, v, _MM_SHUFFLE(2, 3, 0, 1)));
    m = _mm_max_ps(m, _mm_shuffle_ps(m, m, _MM_SHUFFLE(1, 0, 3, 2)));
    return _mm_cvtss_f32(m);
  }
#endif
  float m = q[0];
  for (int a = 1; a < A; ++a) m = q[a] > m ? q[a] : m;
  return m;
}

// (1 - eps) * max + eps * mean over the legal actions, in double, cast to float.
inline float expected_value(const float* q, uint32_t m, float eps) {
  double mx = -std::numeric_limits<double>::infinity();
  double sum = 0.0;
  const int n = popc(m);
  while (m) {
    const double v = static_cast<double>(q[ctz(m)]);
    if (v > mx) mx = v;
    sum += v;
    m &= m - 1;
  }
  const double mean = sum / static_cast<double>(n);
  const double e = static_cast<double>(eps);
  return static_cast<float>((1.0 - e) * mx + e * mean);
}

inline int circ(int a, int b, int n) {
  int d = ((a - b) % n + n) % n;
  return std::min(d, n - d);
}

// core.explore.goal_heading: double atan2, round half to even, mod A.
inline int goal_heading(int64_t cell, int64_t goal, int64_t w, int na) {
  const int64_t r = cell / w, c = cell % w, gr = goal / w, gc = goal % w;
  const double ang = std::atan2(static_cast<double>(r - gr), static_cast<double>(gc - c));
  const double step = 2.0 * M_PI / static_cast<double>(na);
  const int64_t k = static_cast<int64_t>(std::nearbyint(ang / step));
  return static_cast<int>(((k % na) + na) % na);
}

struct Algo {
  int rule;
  bool backtracking, heuristic, staged;
  int64_t heuristic_episodes;
  bool shaping;
  float alpha, gamma, q_init, eps_final;
  float schedule, eps0, eps_min, decay;  // the schedule's float32 [4] as core.explore
  int64_t plan_n;   // planning steps per real step (0: none)
  int planner;      // PLANNER_*
  float theta;      // prioritized sweeping's threshold
};

// an env's AlgoConfig from its AI_* / AF_* rows
inline Algo read_algo(const int64_t* ib, const float* fb) {
  Algo g;
  g.rule = static_cast<int>(ib[AI_UPDATE_RULE]);
  g.backtracking = ib[AI_BACKTRACKING] != 0;
  g.heuristic = ib[AI_HEURISTIC] != 0;
  g.staged = ib[AI_STAGED] != 0;
  g.heuristic_episodes = ib[AI_HEURISTIC_EPISODES];
  g.shaping = ib[AI_SHAPING] != 0;
  g.alpha = fb[AF_ALPHA];
  g.gamma = fb[AF_GAMMA];
  g.q_init = fb[AF_Q_INIT];
  g.eps_final = fb[AF_EPS_FINAL];
  g.schedule = fb[AF_SCHEDULE];
  g.eps0 = fb[AF_EPS0];
  g.eps_min = fb[AF_EPS_MIN];
  g.decay = fb[AF_DECAY];
  g.plan_n = ib[AI_PLANNING_STEPS];
  g.planner = static_cast<int>(ib[AI_PLANNER]);
  g.theta = fb[AF_PLANNING_THRESHOLD];
  return g;
}

// uniform(seed, counter, lane) of core/rng.py, uncached (the planning lane).
inline float uniform_at(int64_t seed, int64_t counter, int lane) {
  const uint64_t s32 = static_cast<uint64_t>((seed ^ (seed >> 32)) & static_cast<int64_t>(RNG_M32));
  const uint64_t k = mix32(static_cast<uint64_t>(((counter >> 32) + static_cast<int64_t>(lane + 1) * RNG_GOLD) &
                                                 static_cast<int64_t>(RNG_M32)));
  uint64_t h = mix32((static_cast<uint64_t>(counter) & RNG_M32) ^ k);
  h = mix32(h ^ s32);
  return static_cast<float>(static_cast<int64_t>(h >> 8)) * (1.0f / 16777216.0f);
}

// a queue entry: pops the largest priority, ties to the smallest index
struct PEntry {
  float p;
  int64_t k;
};
inline bool pe_less(const PEntry& x, const PEntry& y) { return x.p < y.p || (x.p == y.p && x.k > y.k); }

// Explorer.epsilon for one env: stages, then epsilon_at in double, cast to float.
inline float epsilon(const Algo& g, int64_t episode, bool converged) {
  if (g.staged && converged) return g.eps_final;
  if (g.staged && episode <= g.heuristic_episodes) return 1.0f;
  const double kind = g.schedule, e0 = g.eps0, emin = g.eps_min, dec = g.decay;
  const double i = std::max(static_cast<double>(episode), 1.0);
  double eps;
  if (kind == SCHEDULE_CONSTANT) return static_cast<float>(e0);
  if (kind == SCHEDULE_LINEAR)
    eps = e0 - (e0 - emin) * std::min((i - 1.0) / std::max(dec, 1.0), 1.0);
  else if (kind == SCHEDULE_MULTIPLICATIVE)
    eps = e0 * std::pow(dec, i - 1.0);
  else
    eps = e0 / i;
  eps = std::max(eps, emin);
  return static_cast<float>(eps);
}

struct Shared {
  int64_t S, A, W;
  const int32_t* next;    // [M, S, A]
  const uint8_t* lmask;   // [M, S] legal bits
  const double* move_len;  // [A]
  std::vector<uint32_t> rule_mask;  // [R, A] candidate bits per reference heading
  std::vector<int> rule_ref;        // RULE_KIND_*: the goal heading or the previous action
  int64_t max_episodes, repeat;
  int64_t max_env_steps;  // per env, over all episodes (INT64_MAX: none)
  bool stop_on_converge, history;
};

struct EnvIn {
  int64_t map, start, goal, max_steps, seed;
  float rp[RW_STRIDE];  // RW_* reward parameters
  float slip;
  const bool* cands;  // [S] or nullptr
  const float* phi;   // [S] shaping potential, or nullptr (no shaping)
  Algo algo;
  int64_t tlen;       // Watkins trace window (0: no traces)
  const float* tw;    // [tlen] trace weights (gamma * lambda) ** age
};

struct EnvOut {
  float* q;             // [S, A], updated in place
  int64_t* st;          // [ST_STRIDE], updated in place
  double* last_octile;  // updated in place
  int32_t* steps_hist;  // [last - first + 1]: episodes first..last
  bool* succ_hist;
  int64_t first, last;
  // the planning model (core.planning.PlanModel's rows, [S * A] each; nullptr without planning)
  int64_t* pnext;
  float* preward;
  bool* pterm;
  int64_t* pvis;
  int64_t* pcount;
  float* pprio;
};

struct Scratch {
  std::vector<int32_t> visits;
  std::vector<int8_t> heading;
  std::vector<int32_t> start_cells;
  std::vector<int32_t> mem_s;
  std::vector<uint8_t> mem_a;
  std::vector<float> mem_r;
  std::vector<int32_t> tr_s;   // the trace's ring buffer: states, actions, trace indices
  std::vector<uint8_t> tr_a;
  std::vector<int64_t> tr_i;
  std::vector<int64_t> tr_enter;  // [S] the trace index at which each state last entered
  std::vector<PEntry> heap;
};

// what one step did (core.grid.transition): the next cell, the executed heading, the reward
struct Move {
  int64_t next;
  int executed;
  bool bumped, reached;
  float reward;
};

// What an env's walk changes as it goes (a local of EnvLoop::run, so it lives in registers):
// what it carries from episode to episode (the ST_* columns) and the episode in progress.
struct Walk {
  Rng rng;
  int64_t counter, episode, conv_ep, streak, slen, last_moves, successes, total, cell;
  bool converged, finished = false;
  uint64_t sh1, sh2;
  double last_oct;
  int64_t tn = 0, tstart = 0;  // the next trace index, the first live one
  int prev = 0, greedy_next = -1;  // greedy_next: argmax of Q(cell) while still valid
  int64_t vh = 1, plen = 1, t = 0;
  uint64_t h1 = 0, h2 = 0;
  double oct = 0.0;
  bool pending = false, reached = false;  // pending: SARSA's deferred update of (ps, pa, pr)
  int64_t ps = 0;
  int pa = 0;
  float pr = 0.0f, eps = 0.0f;
  size_t mlen = 0;

  explicit Walk(int64_t seed) : rng(seed) {}
};

// One env's training from its state row up to episode out.last: the torch loop's phases for
// a single env (reset, step, book), with the planner and the trace as parts of the step.
template <int A, int RULE, bool HEUR>
struct EnvLoop {
  static constexpr uint32_t ALL = (1u << A) - 1u;
  const Shared& sh;
  const EnvIn& in;
  EnvOut& out;
  Scratch& sc;
  const Algo& g;
  const int64_t S, W, H;
  const int32_t* nxt;
  const uint8_t* lm_tab;
  float* Q;
  double len[A];  // the length step_cells reports for each heading, as the tracker sums it
  const int R;
  const int64_t TL;      // the trace window (0: no traces)
  const int64_t plan_n;  // planning steps per real step (0: no planning)
  const bool prio;       // prioritized sweeping (else Dyna-Q)
  // the hot constants, copied out of the inputs (nothing the loop writes aliases them)
  const float alpha, gamma, p_goal, p_straight, p_diag, p_bump;
  const bool slips;
  const int64_t goal, max_steps, max_env_steps;

  EnvLoop(const Shared& sh_, const EnvIn& in_, EnvOut& out_, Scratch& sc_)
      : sh(sh_), in(in_), out(out_), sc(sc_), g(in_.algo), S(sh_.S), W(sh_.W), H(sh_.S / sh_.W),
        nxt(sh_.next + in_.map * sh_.S * A), lm_tab(sh_.lmask + in_.map * sh_.S), Q(out_.q),
        R(static_cast<int>(sh_.rule_ref.size())), TL(RULE == UPDATE_Q_LEARNING ? in_.tlen : 0),
        plan_n(out_.pnext ? in_.algo.plan_n : 0), prio(plan_n > 0 && in_.algo.planner == PLANNER_PRIORITIZED),
        alpha(in_.algo.alpha), gamma(in_.algo.gamma), p_goal(in_.rp[RW_GOAL]), p_straight(in_.rp[RW_STRAIGHT]),
        p_diag(in_.rp[RW_DIAGONAL]), p_bump(in_.rp[RW_BUMP]), slips(in_.slip > 0.0f), goal(in_.goal),
        max_steps(in_.max_steps), max_env_steps(sh_.max_env_steps) {
    for (int a = 0; a < A; ++a) len[a] = sh.move_len[a];
    mask_illegal(NEG_INF);
    prepare();
  }

  Walk load() const {
    Walk w(in.seed);
    const int64_t* st = out.st;
    w.counter = st[ST_COUNTER];
    w.episode = st[ST_EPISODE];
    w.converged = st[ST_CONVERGED] != 0;
    w.conv_ep = st[ST_CONVERGED_EPISODE];
    w.streak = st[ST_STREAK];
    w.sh1 = static_cast<uint64_t>(st[ST_PATH_HASH1]);
    w.sh2 = static_cast<uint64_t>(st[ST_PATH_HASH2]);
    w.slen = st[ST_PATH_LENGTH];
    w.last_moves = st[ST_LAST_MOVES];
    w.successes = st[ST_SUCCESSES];
    w.total = st[ST_TOTAL_STEPS];
    w.last_oct = *out.last_octile;
    w.cell = st[ST_CELL];
    return w;
  }

  void store(const Walk& w) {
    int64_t* st = out.st;
    st[ST_CONVERGED] = w.converged;
    st[ST_CONVERGED_EPISODE] = w.conv_ep;
    st[ST_EPISODE] = w.episode;
    st[ST_SUCCESSES] = w.successes;
    st[ST_TOTAL_STEPS] = w.total;
    st[ST_LAST_MOVES] = w.last_moves;
    st[ST_CELL] = w.cell;
    st[ST_FINISHED] = w.finished;
    st[ST_COUNTER] = w.counter;
    st[ST_STREAK] = w.streak;
    st[ST_PATH_HASH1] = static_cast<int64_t>(w.sh1);
    st[ST_PATH_HASH2] = static_cast<int64_t>(w.sh2);
    st[ST_PATH_LENGTH] = w.slen;
    *out.last_octile = w.last_oct;
  }

  // The working table holds -inf in the illegal slots of every cell with a legal move (never
  // updated: every action taken there is legal), so torch's masked argmax / max are plain ones;
  // at the end they go back to q_init.
  void mask_illegal(float v) {
    for (int64_t c = 0; c < S; ++c) {
      const uint32_t m = lm_tab[c] ? lm_tab[c] : ALL;
      for (int a = 0; a < A; ++a)
        if (!((m >> a) & 1u)) Q[c * A + a] = v;
    }
  }

  // the scratch this env's algorithm needs: visit counts, start cells, the trace, the memory, the queue
  void prepare() {
    if (HEUR) {
      sc.visits.assign(S, 0);
      sc.heading.assign(S, -1);
    }
    if (in.start < 0) {
      sc.start_cells.clear();
      for (int64_t c = 0; c < S; ++c)
        if (in.cands[c]) sc.start_cells.push_back(static_cast<int32_t>(c));
    }
    if (TL > 0) {
      sc.tr_s.assign(static_cast<size_t>(TL), 0);
      sc.tr_a.assign(static_cast<size_t>(TL), 0);
      sc.tr_i.assign(static_cast<size_t>(TL), -1);
      sc.tr_enter.assign(static_cast<size_t>(S), -1);
    }
    if (g.backtracking) {
      const size_t cap = static_cast<size_t>(std::min<int64_t>(in.max_steps, 1 << 16));
      sc.mem_s.resize(cap);
      sc.mem_a.resize(cap);
      sc.mem_r.resize(cap);
    }
    sc.heap.clear();
    if (prio) rebuild_queue();
  }

  int heading(int64_t c) {
    int8_t h = sc.heading[c];
    if (h < 0) {
      h = static_cast<int8_t>(goal_heading(c, in.goal, W, A));
      sc.heading[c] = h;
    }
    return h;
  }

  void run() {
    Walk w = load();
    while (true) {
      reset(w);
      while (!step(w)) {
      }
      if (!book(w)) break;
    }
    mask_illegal(g.q_init);
    store(w);
  }

  // ---- reset (GridProblem.reset_cells, EpisodeTracker.start, TDLearner.forget)
  void reset(Walk& w) {
    if (in.start >= 0) {
      w.cell = in.start;
    } else {
      const int64_t n = static_cast<int64_t>(sc.start_cells.size());
      if (n == 0) {
        w.cell = 0;
      } else {
        int64_t k = static_cast<int64_t>(w.rng(w.counter, LANE_START) * static_cast<float>(n));
        if (k > n - 1) k = n - 1;
        w.cell = sc.start_cells[k];
      }
    }
    w.prev = 0;
    w.vh = 1;
    if (HEUR) {
      std::fill(sc.visits.begin(), sc.visits.end(), 0);
      sc.visits[w.cell] = 1;
      w.prev = heading(w.cell);
    }
    w.h1 = static_cast<uint64_t>(w.cell + 1) % HASH_M1;
    w.h2 = static_cast<uint64_t>(w.cell + 1) % HASH_M2;
    w.plen = 1;
    w.t = 0;
    w.oct = 0.0;
    w.pending = false;
    w.ps = 0;
    w.pa = 0;
    w.pr = 0.0f;
    w.mlen = 0;
    w.greedy_next = -1;
    w.eps = epsilon(g, w.episode, w.converged);
    w.reached = false;
    w.tstart = w.tn;  // the trace is cleared at every episode end
  }

  // ---- one step (TorchLoop._step); true when the episode ended
  bool step(Walk& w) {
    const uint32_t lm = lm_tab[w.cell];
    float* qrow = Q + w.cell * A;
    const int a = select(w, lm, qrow);
    if (w.pending) apply_pending(w, qrow[a]);
    const Move mv = transition(w, a, lm);
    ++w.counter;
    ++w.t;
    // the step cap, or the step that spends the env's budget of env steps
    const bool trunc = (w.t >= max_steps || w.total + w.t >= max_env_steps) && !mv.reached;
    w.reached = mv.reached;
    const int am = observe(w, a, qrow, mv, trunc);
    if (g.backtracking) remember(w, a, mv.reward);
    track(w, a, mv, am);
    return mv.reached || trunc;
  }

  // Explorer.select: epsilon-greedy, the random action from the first rule with a legal candidate
  int select(Walk& w, uint32_t lm, const float* qrow) {
    if (w.rng(w.counter, LANE_EXPLORE) < w.eps) {
      uint32_t cand = lm;
      if (HEUR && w.vh - 1 < REPEAT_LIMIT) {
        const int ag = heading(w.cell);
        for (int r = 0; r < R; ++r) {
          const int ref = sh.rule_ref[r] == RULE_KIND_TOWARD_GOAL ? ag : w.prev;
          const uint32_t m = sh.rule_mask[r * A + ref] & lm;
          if (m) {
            cand = m;
            break;
          }
        }
      }
      if (!cand) cand = ALL;
      return choose_bit(cand, w.rng(w.counter, LANE_CHOICE));
    }
    return w.greedy_next >= 0 ? w.greedy_next : argmax_row<A>(qrow);
  }

  // TDLearner.apply_pending: SARSA's deferred update, now that the next action is known
  void apply_pending(Walk& w, float q_next) {
    const float target = w.pr + gamma * q_next;
    float& qo = Q[w.ps * A + w.pa];
    qo = qo + alpha * (target - qo);
    w.pending = false;
  }


  // core.grid.transition: slip, move, reward (then the learner's shaping)
  Move transition(Walk& w, int a, uint32_t lm) {
    int ex = a;
    if (slips && w.rng(w.counter, LANE_SLIP) < in.slip) {
      const int turn = w.rng(w.counter, LANE_SLIP_DIR) < 0.5f ? -1 : 1;
      ex = ((a + turn) % A + A) % A;
    }
    Move mv;
    mv.next = nxt[w.cell * A + ex];
    mv.executed = ex;
    mv.bumped = !((lm >> ex) & 1u);
    mv.reached = mv.next == goal;
    const bool is_diag = (A == 8) && (ex & 1);
    float r = is_diag ? p_diag : p_straight;
    r = r + p_bump * static_cast<float>(mv.bumped);
    r = r + p_goal * static_cast<float>(mv.reached);
    if (in.phi) r = (r + gamma * (mv.reached ? 0.0f : in.phi[mv.next])) - in.phi[w.cell];  // the learner's reward
    mv.reward = r;
    return mv;
  }

  // TDLearner.observe: the rule's target and update (SARSA defers it), the trace, the planner;
  // returns the argmax of the next row where the Q-learning target took it (else -1)
  int observe(Walk& w, int a, float* qrow, const Move& mv, bool trunc) {
    const float* nq = Q + mv.next * A;
    int am = -1;
    bool now = true;
    const float target = rule_target(w, a, mv, trunc, nq, now, am);
    float tq = 0.0f, q_old = 0.0f;
    if (plan_n > 0) {  // the Q-learning target and Q(s, a) before the update (the queue's error)
      q_old = qrow[a];
      if constexpr (RULE == UPDATE_Q_LEARNING) {
        tq = target;
      } else {
        tq = mv.reached ? mv.reward + 0.0f : mv.reward + gamma * max_row<A>(nq);
      }
    }
    if (TL > 0) {
      trace_update(w, a, qrow, target);
    } else if (now) {
      float& qo = qrow[a];
      qo = qo + alpha * (target - qo);
    }
    if (plan_n > 0) {
      model_update(w.cell * A + a, mv, std::fabs(tq - q_old));
      plan(w);
    }
    return am;
  }

  // the update rule's target (core.td); SARSA off the episode's end defers it (now = false)
  float rule_target(Walk& w, int a, const Move& mv, bool trunc, const float* nq, bool& now, int& am) {
    const float r = mv.reward;
    if constexpr (RULE == UPDATE_SARSA) {
      if (mv.reached) return r;
      if (trunc) return r + gamma * expected_value(nq, next_bits(mv.next), w.eps);
      now = false;
      w.pending = true;
      w.ps = w.cell;
      w.pa = a;
      w.pr = r;
      return 0.0f;
    } else if constexpr (RULE == UPDATE_EXPECTED_SARSA) {
      return mv.reached ? r + 0.0f : r + gamma * expected_value(nq, next_bits(mv.next), w.eps);
    } else {
      if (mv.reached) return r + 0.0f;
      float mx;
      am = argmax_max_row<A>(nq, mx);
      return r + gamma * mx;
    }
  }

  uint32_t next_bits(int64_t c) const {
    const uint32_t m = lm_tab[c];
    return m ? m : ALL;
  }

  // Watkins Q(lambda) (core/traces.py): Q-learning's update, then the trace's
  void trace_update(Walk& w, int a, float* qrow, float target) {
    float& qo = qrow[a];
    if (qo < max_row<A>(qrow)) w.tstart = w.tn;  // not greedy: the trace is cut
    const float d = alpha * (target - qo);
    qo = qo + d;
    sc.tr_enter[w.cell] = w.tn;  // replacing: older entries of this state leave
    const int64_t slot = w.tn % TL;
    sc.tr_s[slot] = static_cast<int32_t>(w.cell);
    sc.tr_a[slot] = static_cast<uint8_t>(a);
    sc.tr_i[slot] = w.tn;
    const int64_t n_old = std::min<int64_t>(TL - 1, w.tn - w.tstart);
    for (int64_t k = 1; k <= n_old; ++k) {
      const int64_t j = (w.tn - k) % TL;
      const int64_t sj = sc.tr_s[j];
      if (sc.tr_enter[sj] != w.tn - k) continue;  // replaced by a later visit of its state
      float& qj = Q[sj * A + sc.tr_a[j]];
      qj = qj + d * in.tw[k];
    }
    ++w.tn;
  }

  // ---- the planner (core.planning): the learned model, its queue, the backups
  void model_update(int64_t k, const Move& mv, float error) {
    if (out.pnext[k] < 0) out.pvis[(*out.pcount)++] = k;
    out.pnext[k] = mv.next;
    out.preward[k] = mv.reward;
    out.pterm[k] = mv.reached;
    if (prio) queue(k, error);
  }

  // the queue from the dense table (deterministic: the table alone decides every pop)
  void rebuild_queue() {
    std::vector<PEntry>& heap = sc.heap;
    heap.clear();
    for (int64_t k = 0; k < S * A; ++k)
      if (out.pprio[k] > 0.0f) heap.push_back(PEntry{out.pprio[k], k});
    std::make_heap(heap.begin(), heap.end(), pe_less);
  }

  void queue(int64_t k, float p) {  // P = max(P, p) if p > theta
    if (p > g.theta && p > out.pprio[k]) {
      out.pprio[k] = p;
      if (sc.heap.size() >= static_cast<size_t>(4 * S * A)) rebuild_queue();  // drop the stale entries
      sc.heap.push_back(PEntry{p, k});
      std::push_heap(sc.heap.begin(), sc.heap.end(), pe_less);
    }
  }

  // the highest live entry of the queue (-1: none)
  int64_t pop_queue() {
    std::vector<PEntry>& heap = sc.heap;
    while (!heap.empty()) {
      std::pop_heap(heap.begin(), heap.end(), pe_less);
      const PEntry e = heap.back();
      heap.pop_back();
      if (e.p == out.pprio[e.k] && e.p > 0.0f) return e.k;
    }
    return -1;
  }

  void backup(int64_t k) {  // the Q-learning backup of pair k on the model
    float target;
    if (out.pterm[k]) {
      target = out.preward[k] + 0.0f;
    } else {
      target = out.preward[k] + gamma * max_row<A>(Q + out.pnext[k] * A);
    }
    float& qo = Q[k];
    qo = qo + alpha * (target - qo);
  }

  void plan(Walk& w) {
    for (int64_t j = 0; j < plan_n; ++j) {
      if (!prio) {
        plan_random(w, j);
        continue;
      }
      const int64_t k = pop_queue();
      if (k < 0) continue;  // nothing queued
      out.pprio[k] = 0.0f;
      if (out.pnext[k] < 0) continue;
      backup(k);
      queue_predecessors(k / A);
    }
  }

  // Dyna-Q: a uniform visited pair (Lane.PLAN at counter * N + j)
  void plan_random(Walk& w, int64_t j) {
    const int64_t n = *out.pcount;
    if (n <= 0) return;
    int64_t i = static_cast<int64_t>(uniform_at(in.seed, w.counter * plan_n + j, LANE_PLAN) * static_cast<float>(n));
    if (i > n - 1) i = n - 1;
    const int64_t k = out.pvis[i];
    if (out.pnext[k] >= 0) backup(k);
  }

  // prioritized sweeping: queue the modelled pairs that lead into s (from its 3x3 neighbourhood)
  void queue_predecessors(int64_t s) {
    const int64_t y = s / W, x = s % W;
    const float v = max_row<A>(Q + s * A);
    for (int64_t dy = -1; dy <= 1; ++dy)
      for (int64_t dx = -1; dx <= 1; ++dx) {
        const int64_t py = y + dy, px = x + dx;
        if (py < 0 || py >= H || px < 0 || px >= W) continue;
        const int64_t pc = py * W + px;
        for (int a2 = 0; a2 < A; ++a2) {
          const int64_t kp = pc * A + a2;
          if (out.pnext[kp] != s) continue;
          const float t2 = out.pterm[kp] ? out.preward[kp] + 0.0f : out.preward[kp] + gamma * v;
          queue(kp, std::fabs(t2 - Q[kp]));
        }
      }
  }

  // TDLearner's backtracking memory (Alg. 2's chain)
  void remember(Walk& w, int a, float r) {
    if (w.mlen == sc.mem_s.size()) {
      sc.mem_s.resize(2 * w.mlen + 1);
      sc.mem_a.resize(2 * w.mlen + 1);
      sc.mem_r.resize(2 * w.mlen + 1);
    }
    sc.mem_s[w.mlen] = static_cast<int32_t>(w.cell);
    sc.mem_a[w.mlen] = static_cast<uint8_t>(a);
    sc.mem_r[w.mlen] = r;
    ++w.mlen;
  }

  // EpisodeTracker.step: the previous action, visits, the path hash and its octile length
  void track(Walk& w, int a, const Move& mv, int am) {
    const int64_t nc = mv.next;
    w.prev = a;
    if (HEUR) w.vh = ++sc.visits[nc];
    w.h1 = (w.h1 * HASH_P1 + static_cast<uint64_t>(nc + 1)) % HASH_M1;
    w.h2 = (w.h2 * HASH_P2 + static_cast<uint64_t>(nc + 1)) % HASH_M2;
    ++w.plen;
    w.oct += mv.bumped ? 0.0 : len[mv.executed];
    // the row of nc is unchanged since its argmax was taken unless this step updated it
    // (a trace or a planning update may have changed any row)
    w.greedy_next = nc != w.cell && TL == 0 && plan_n == 0 ? am : -1;
    w.cell = nc;
  }

  // ---- the episode's end (TorchLoop._book): the reverse sweep, the stop rule, the metrics;
  // false once the env stops (finished, or the chunk's last episode is done)
  bool book(Walk& w) {
    w.total += w.t;
    if (w.reached && g.backtracking && w.mlen > 0) sweep(w);
    const bool same = w.h1 == w.sh1 && w.h2 == w.sh2 && w.plen == w.slen && w.streak > 0;
    w.streak = w.reached ? (same ? w.streak + 1 : 1) : 0;
    if (w.reached) {
      w.sh1 = w.h1;
      w.sh2 = w.h2;
      w.slen = w.plen;
      w.last_moves = w.t;
      w.last_oct = w.oct;
      ++w.successes;
    }
    const bool newly = !w.converged && w.streak >= sh.repeat;
    if (newly) {
      w.converged = true;
      w.conv_ep = w.episode;
    }
    if (sh.history) {
      const int64_t col = w.episode - out.first;  // first <= episode <= last (checked by train)
      out.steps_hist[col] = static_cast<int32_t>(w.t);
      out.succ_hist[col] = w.reached;
    }
    if (w.episode >= sh.max_episodes || w.total >= max_env_steps || (newly && sh.stop_on_converge)) {
      w.finished = true;
      return false;
    }
    ++w.episode;
    return w.episode <= out.last;
  }

  // TDLearner.sweep (Alg. 2): the chain's backups from its last transition back to its first
  void sweep(Walk& w) {
    for (size_t k = w.mlen; k-- > 0;) {
      float target;
      if (k == w.mlen - 1) {
        target = sc.mem_r[k] + 0.0f;
      } else {
        target = sc.mem_r[k] + gamma * max_row<A>(Q + static_cast<int64_t>(sc.mem_s[k + 1]) * A);
      }
      float& qo = Q[static_cast<int64_t>(sc.mem_s[k]) * A + sc.mem_a[k]];
      qo = qo + alpha * (target - qo);
    }
  }
};

template <int A, int RULE, bool HEUR>
void run_env(const Shared& sh, const EnvIn& in, EnvOut& out, Scratch& sc) {
  if (out.st[ST_FINISHED] || out.st[ST_EPISODE] > out.last) return;
  EnvLoop<A, RULE, HEUR>(sh, in, out, sc).run();
}

template <int A>
void dispatch_a(const Shared& sh, const EnvIn& in, EnvOut& out, Scratch& sc) {
  const bool h = in.algo.heuristic;
  switch (in.algo.rule) {
    case UPDATE_SARSA:
      return h ? run_env<A, UPDATE_SARSA, true>(sh, in, out, sc) : run_env<A, UPDATE_SARSA, false>(sh, in, out, sc);
    case UPDATE_EXPECTED_SARSA:
      return h ? run_env<A, UPDATE_EXPECTED_SARSA, true>(sh, in, out, sc)
               : run_env<A, UPDATE_EXPECTED_SARSA, false>(sh, in, out, sc);
    default:
      return h ? run_env<A, UPDATE_Q_LEARNING, true>(sh, in, out, sc)
               : run_env<A, UPDATE_Q_LEARNING, false>(sh, in, out, sc);
  }
}

void dispatch(const Shared& sh, const EnvIn& in, EnvOut& out, Scratch& sc) {
  if (sh.A == 8)
    dispatch_a<8>(sh, in, out, sc);
  else
    dispatch_a<4>(sh, in, out, sc);
}

// ---- the op's boundary: groups checked against layout's TensorSpecs

using Group = c10::Dict<std::string, at::Tensor>;
using Dims = std::map<std::string, int64_t>;

// a shape symbol's size: an int, a product ("S*A") of bound symbols, or a symbol (bound to
// `seen` where it first appears)
int64_t dim_size(const std::string& sym, Dims& dims, int64_t seen, const std::string& what) {
  if (!sym.empty() && sym[0] >= '0' && sym[0] <= '9') return std::stoll(sym);
  const size_t star = sym.find('*');
  if (star != std::string::npos)
    return dim_size(sym.substr(0, star), dims, -1, what) * dim_size(sym.substr(star + 1), dims, -1, what);
  const auto it = dims.find(sym);
  if (it != dims.end()) return it->second;
  TORCH_CHECK_VALUE(seen >= 0, "native train: ", what, ": the size ", sym, " is not known yet");
  dims[sym] = seen;
  return seen;
}

void check_tensor(const at::Tensor& t, const TensorSpec& s, Dims& dims) {
  const std::string what = std::string(s.group) + "['" + s.name + "']";
  TORCH_CHECK_VALUE(t.defined() && t.device().is_cpu(), "native train: ", what, " must be a CPU tensor");
  TORCH_CHECK_VALUE(t.scalar_type() == s.dtype, "native train: ", what, " has dtype ", t.scalar_type(),
                    ", expected ", s.dtype);
  const std::string shape(s.shape);
  std::vector<std::string> syms;
  for (size_t i = 0;;) {
    const size_t j = shape.find(',', i);
    syms.push_back(shape.substr(i, j == std::string::npos ? std::string::npos : j - i));
    if (j == std::string::npos) break;
    i = j + 1;
  }
  TORCH_CHECK_VALUE(t.dim() == static_cast<int64_t>(syms.size()), "native train: ", what, " has shape ", t.sizes(),
                    ", expected [", s.shape, "]");
  std::vector<int64_t> want;
  for (size_t i = 0; i < syms.size(); ++i) want.push_back(dim_size(syms[i], dims, t.size(i), what));
  TORCH_CHECK_VALUE(t.sizes() == at::IntArrayRef(want), "native train: ", what, " has shape ", t.sizes(),
                    ", expected [", s.shape, "] = ", at::IntArrayRef(want));
  TORCH_CHECK_VALUE(t.is_contiguous(), "native train: ", what, " must be contiguous");
}

// the group's tensors in layout order (undefined where an optional one is left out)
template <size_t N>
std::vector<at::Tensor> take_group(const Group& d, const TensorSpec (&specs)[N], Dims& dims) {
  for (const auto& kv : d) {
    bool known = false;
    for (const TensorSpec& s : specs) known = known || kv.key() == s.name;
    TORCH_CHECK_VALUE(known, "native train: ", specs[0].group, " has an unknown tensor '", kv.key(), "'");
  }
  std::vector<at::Tensor> out(N);
  for (size_t i = 0; i < N; ++i) {
    const auto it = d.find(specs[i].name);
    if (it == d.end()) {
      TORCH_CHECK_VALUE(specs[i].optional, "native train: ", specs[i].group, " lacks the tensor '", specs[i].name, "'");
      continue;
    }
    check_tensor(it->value(), specs[i], dims);
    out[i] = it->value();
  }
  return out;
}

std::vector<int64_t> take_settings(const c10::Dict<std::string, int64_t>& d) {
  for (const auto& kv : d) {
    bool known = false;
    for (const char* n : SETTING_NAMES) known = known || kv.key() == n;
    TORCH_CHECK_VALUE(known, "native train: settings has an unknown entry '", kv.key(), "'");
  }
  std::vector<int64_t> out(SET_N);
  for (int i = 0; i < SET_N; ++i) {
    const auto it = d.find(SETTING_NAMES[i]);
    TORCH_CHECK_VALUE(it != d.end(), "native train: settings lacks '", SETTING_NAMES[i], "'");
    out[i] = it->value();
  }
  return out;
}

template <typename T>
T* ptr(const std::vector<at::Tensor>& g, int i) {
  return g[i].defined() ? g[i].data_ptr<T>() : nullptr;
}

// the checked groups and their sizes
struct Inputs {
  std::vector<at::Tensor> p, a, r;
  std::vector<int64_t> set;
  int64_t M, S, A, B, K;
  bool planning;
};

Inputs check_inputs(const Group& problem, const Group& algos, const Group& run,
                    const c10::Dict<std::string, int64_t>& settings) {
  Dims dims;
  Inputs in;
  in.p = take_group(problem, PROBLEM_TENSORS, dims);
  in.a = take_group(algos, ALGOS_TENSORS, dims);
  in.r = take_group(run, RUN_TENSORS, dims);
  in.set = take_settings(settings);
  in.M = dims.at("M");
  in.S = dims.at("S");
  in.A = dims.at("A");
  in.B = dims.at("B");
  in.K = in.S * in.A;
  TORCH_CHECK_VALUE(in.A == 4 || in.A == 8, "the native trainer supports 4 or 8 actions, got ", in.A);
  const int64_t* s = in.set.data();
  TORCH_CHECK_VALUE(s[SET_WIDTH] >= 1 && in.S % s[SET_WIDTH] == 0, "width must divide the number of cells");
  TORCH_CHECK_VALUE(s[SET_MAX_EPISODES] >= 1 && s[SET_REPEAT] >= 1, "max_episodes and repeat must be >= 1");
  TORCH_CHECK_VALUE(s[SET_MAX_ENV_STEPS] >= 1, "max_env_steps must be >= 1");
  TORCH_CHECK_VALUE(s[SET_FIRST] >= 1 && s[SET_FIRST] <= s[SET_LAST] && s[SET_LAST] <= s[SET_MAX_EPISODES],
                    "need 1 <= first <= last <= max_episodes");
  int n_plan = 0;
  for (int i = RUN_PLAN_NEXT; i <= RUN_PLAN_PRIORITY; ++i) n_plan += in.r[i].defined();
  TORCH_CHECK_VALUE(n_plan == 0 || n_plan == RUN_PLAN_PRIORITY - RUN_PLAN_NEXT + 1,
                    "the planning model needs all six tensors");
  in.planning = n_plan > 0;
  return in;
}

void check_model(const Inputs& in) {
  const int64_t B = in.B, S = in.S, K = in.K;
  const int64_t* pn = ptr<int64_t>(in.r, RUN_PLAN_NEXT);
  const int64_t* pv = ptr<int64_t>(in.r, RUN_PLAN_VISITED);
  const int64_t* pc = ptr<int64_t>(in.r, RUN_PLAN_COUNT);
  for (int64_t b = 0; b < B; ++b) {
    TORCH_CHECK(pc[b] >= 0 && pc[b] <= K, "env ", b, ": plan_count out of range");
    for (int64_t k = 0; k < K; ++k) {
      TORCH_CHECK(pn[b * K + k] >= -1 && pn[b * K + k] < S, "env ", b, ": plan_next out of range");
      if (k < pc[b]) TORCH_CHECK(pv[b * K + k] >= 0 && pv[b * K + k] < K, "env ", b, ": plan_visited out of range");
    }
  }
}

// each env's rows in range, its state row runnable from episode `first`
void check_envs(const Inputs& in) {
  const int64_t* mi = ptr<int64_t>(in.p, PROBLEM_MAP_INDEX);
  const int64_t* st = ptr<int64_t>(in.p, PROBLEM_START_CELL);
  const int64_t* gc = ptr<int64_t>(in.p, PROBLEM_GOAL_CELL);
  const int64_t* ms = ptr<int64_t>(in.p, PROBLEM_MAX_STEPS);
  const bool* cands = ptr<bool>(in.p, PROBLEM_START_CANDIDATES);
  const int64_t* ai = ptr<int64_t>(in.a, ALGOS_ALGO_INT);
  const int64_t* tl = ptr<int64_t>(in.a, ALGOS_TRACE_LEN);
  const int64_t* to = ptr<int64_t>(in.a, ALGOS_TRACE_OFF);
  const int64_t n_tw = in.a[ALGOS_TRACE_W].size(0);
  const bool pot = in.a[ALGOS_POTENTIAL].defined();
  const int64_t* sp = ptr<int64_t>(in.r, RUN_STATE);
  const int64_t first = in.set[SET_FIRST], max_episodes = in.set[SET_MAX_EPISODES];
  for (int64_t b = 0; b < in.B; ++b) {
    const int64_t* ib = ai + b * AI_STRIDE;
    TORCH_CHECK(mi[b] >= 0 && mi[b] < in.M, "env ", b, ": map_index out of range");
    TORCH_CHECK(gc[b] >= 0 && gc[b] < in.S, "env ", b, ": goal_cell out of range");
    TORCH_CHECK(st[b] < in.S, "env ", b, ": start_cell out of range");
    TORCH_CHECK(st[b] >= 0 || cands != nullptr, "env ", b, ": a random start needs start_candidates");
    TORCH_CHECK(ms[b] >= 1, "env ", b, ": max_steps must be >= 1");
    TORCH_CHECK(ib[AI_UPDATE_RULE] >= UPDATE_Q_LEARNING && ib[AI_UPDATE_RULE] <= UPDATE_EXPECTED_SARSA, "env ", b,
                ": unknown update rule");
    TORCH_CHECK(!ib[AI_SHAPING] || pot, "env ", b, ": shaping needs the potential");
    TORCH_CHECK(tl[b] >= 0 && to[b] >= 0 && to[b] + tl[b] <= n_tw, "env ", b, ": trace table out of range");
    TORCH_CHECK(tl[b] == 0 || ib[AI_UPDATE_RULE] == UPDATE_Q_LEARNING, "env ", b,
                ": Watkins traces need the Q-learning rule");
    TORCH_CHECK(ib[AI_PLANNING_STEPS] >= 0 && (ib[AI_PLANNING_STEPS] == 0 || in.planning), "env ", b,
                ": planning_steps > 0 needs the planning model");
    const int64_t* s = sp + b * ST_STRIDE;
    TORCH_CHECK(s[ST_FINISHED] || (s[ST_EPISODE] >= first && s[ST_EPISODE] <= max_episodes), "env ", b,
                ": its next episode ", s[ST_EPISODE], " is not in ", first, "..", max_episodes);
    TORCH_CHECK(s[ST_CELL] >= 0 && s[ST_CELL] < in.S && s[ST_COUNTER] >= 0, "env ", b, ": state out of range");
  }
}

// the maps as int32 next cells and legal bitmasks per (map, cell)
void build_maps(const Inputs& in, std::vector<int32_t>& next32, std::vector<uint8_t>& lmask) {
  const int64_t MS = in.M * in.S, A = in.A;
  const int64_t* nc64 = ptr<int64_t>(in.p, PROBLEM_NEXT_CELL);
  const bool* lg = ptr<bool>(in.p, PROBLEM_LEGAL);
  next32.resize(static_cast<size_t>(MS * A));
  lmask.resize(static_cast<size_t>(MS));
  for (int64_t i = 0; i < MS; ++i) {
    uint32_t m = 0;
    for (int64_t a = 0; a < A; ++a) {
      const int64_t v = nc64[i * A + a];
      TORCH_CHECK(v >= 0 && v < in.S, "next_cell out of range");
      next32[i * A + a] = static_cast<int32_t>(v);
      if (lg[i * A + a]) m |= 1u << a;
    }
    lmask[i] = static_cast<uint8_t>(m);
  }
}

// the heuristic rules as candidate masks per reference heading
void build_rules(const Inputs& in, Shared& sh) {
  const at::Tensor& rules = in.a[ALGOS_RULES];
  const int64_t R = rules.size(0), A = in.A;
  const int64_t* rl = rules.data_ptr<int64_t>();
  sh.rule_mask.assign(static_cast<size_t>(R * A), 0u);
  for (int64_t r = 0; r < R; ++r) {
    const int64_t kind = rl[r * RL_STRIDE + RL_KIND], param = rl[r * RL_STRIDE + RL_PARAM];
    TORCH_CHECK(kind == RULE_KIND_TOWARD_GOAL || kind == RULE_KIND_KEEP_HEADING,
                "rule kind must be 0 (TowardGoal) or 1 (KeepHeading)");
    sh.rule_ref.push_back(static_cast<int>(kind));
    for (int h = 0; h < A; ++h) {
      uint32_t m = 0;
      for (int a = 0; a < A; ++a) {
        const int d = circ(a, h, static_cast<int>(A));
        if (kind == RULE_KIND_TOWARD_GOAL ? d == param : d <= param) m |= 1u << a;
      }
      sh.rule_mask[r * A + h] = m;
    }
  }
}

EnvIn env_in(const Inputs& in, int64_t b) {
  const int64_t* ai = ptr<int64_t>(in.a, ALGOS_ALGO_INT);
  const float* af = ptr<float>(in.a, ALGOS_ALGO_FLOAT);
  const float* rw = ptr<float>(in.p, PROBLEM_REWARD);
  const bool* cands = ptr<bool>(in.p, PROBLEM_START_CANDIDATES);
  const float* slip = ptr<float>(in.p, PROBLEM_SLIP_PROB);
  const float* pot = ptr<float>(in.a, ALGOS_POTENTIAL);
  EnvIn e;
  e.map = ptr<int64_t>(in.p, PROBLEM_MAP_INDEX)[b];
  e.start = ptr<int64_t>(in.p, PROBLEM_START_CELL)[b];
  e.goal = ptr<int64_t>(in.p, PROBLEM_GOAL_CELL)[b];
  e.max_steps = ptr<int64_t>(in.p, PROBLEM_MAX_STEPS)[b];
  e.seed = ptr<int64_t>(in.p, PROBLEM_SEEDS)[b];
  for (int i = 0; i < RW_STRIDE; ++i) e.rp[i] = rw[b * RW_STRIDE + i];
  e.slip = slip ? slip[b] : 0.0f;
  e.cands = cands ? cands + b * in.S : nullptr;
  e.algo = read_algo(ai + b * AI_STRIDE, af + b * AF_STRIDE);
  e.tlen = ptr<int64_t>(in.a, ALGOS_TRACE_LEN)[b];
  e.tw = ptr<float>(in.a, ALGOS_TRACE_W) + ptr<int64_t>(in.a, ALGOS_TRACE_OFF)[b];
  e.phi = e.algo.shaping ? pot + b * in.S : nullptr;
  return e;
}

EnvOut env_out(const Inputs& in, int64_t b, at::Tensor& steps_hist, at::Tensor& succ_hist) {
  const int64_t K = in.K, EH = steps_hist.size(1);
  const bool pl = in.planning;
  EnvOut o;
  o.q = ptr<float>(in.r, RUN_Q) + b * K;
  o.st = ptr<int64_t>(in.r, RUN_STATE) + b * ST_STRIDE;
  o.last_octile = ptr<double>(in.r, RUN_OCTILE) + b;
  o.steps_hist = steps_hist.data_ptr<int32_t>() + b * EH;
  o.succ_hist = succ_hist.data_ptr<bool>() + b * EH;
  o.first = in.set[SET_FIRST];
  o.last = in.set[SET_LAST];
  o.pnext = pl ? ptr<int64_t>(in.r, RUN_PLAN_NEXT) + b * K : nullptr;
  o.preward = pl ? ptr<float>(in.r, RUN_PLAN_REWARD) + b * K : nullptr;
  o.pterm = pl ? ptr<bool>(in.r, RUN_PLAN_TERMINAL) + b * K : nullptr;
  o.pvis = pl ? ptr<int64_t>(in.r, RUN_PLAN_VISITED) + b * K : nullptr;
  o.pcount = pl ? ptr<int64_t>(in.r, RUN_PLAN_COUNT) + b : nullptr;
  o.pprio = pl ? ptr<float>(in.r, RUN_PLAN_PRIORITY) + b * K : nullptr;
  return o;
}

// Advance every unfinished env from its state (the run group: updated in place) through
// episode `last` at most; returns the history of episodes first..last ([B, last - first + 1],
// zeros where an env ran no such episode; [B, 0] without history).
std::tuple<at::Tensor, at::Tensor> train(Group problem, Group algos, Group run,
                                         c10::Dict<std::string, int64_t> settings) {
  const Inputs in = check_inputs(problem, algos, run, settings);
  if (in.planning) check_model(in);
  check_envs(in);
  std::vector<int32_t> next32;
  std::vector<uint8_t> lmask;
  build_maps(in, next32, lmask);
  Shared sh;
  sh.S = in.S;
  sh.A = in.A;
  sh.W = in.set[SET_WIDTH];
  sh.next = next32.data();
  sh.lmask = lmask.data();
  sh.move_len = ptr<double>(in.p, PROBLEM_MOVE_LEN);
  sh.max_episodes = in.set[SET_MAX_EPISODES];
  sh.repeat = in.set[SET_REPEAT];
  sh.max_env_steps = in.set[SET_MAX_ENV_STEPS];
  sh.stop_on_converge = in.set[SET_STOP_ON_CONVERGE] != 0;
  sh.history = in.set[SET_HISTORY] != 0;
  build_rules(in, sh);

  const int64_t B = in.B, EH = sh.history ? in.set[SET_LAST] - in.set[SET_FIRST] + 1 : 0;
  auto opt = at::TensorOptions().device(at::kCPU);
  at::Tensor steps_hist = at::zeros({B, EH}, opt.dtype(at::kInt));
  at::Tensor succ_hist = at::zeros({B, EH}, opt.dtype(at::kBool));
  std::atomic<int64_t> next_env{0};
  const int64_t n_workers = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), B));
  at::parallel_for(0, n_workers, 1, [&](int64_t w0, int64_t w1) {
    for (int64_t w = w0; w < w1; ++w) {
      Scratch sc;
      for (int64_t b = next_env.fetch_add(1); b < B; b = next_env.fetch_add(1)) {
        const EnvIn e = env_in(in, b);
        EnvOut o = env_out(in, b, steps_hist, succ_hist);
        dispatch(sh, e, o, sc);
      }
    }
  });
  return {steps_hist, succ_hist};
}

}  // namespace

TORCH_LIBRARY(iql_torch_native, m) {
  // the groups are dicts (checked by name in train), so the op has no tensor argument to dispatch
  // on: one kernel for every key; the run group's tensors are updated in place
  m.def("train(Dict(str, Tensor) problem, Dict(str, Tensor) algos, Dict(str, Tensor) run, "
        "Dict(str, int) settings) -> (Tensor, Tensor)",
        &train);
}
