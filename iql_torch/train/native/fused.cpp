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
// Registered as torch.ops.iql_torch_native.train (see iql_torch/native/__init__.py).

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <tuple>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace {

constexpr uint64_t M32 = 0xFFFFFFFFull;
constexpr uint64_t MUL = 0x45D9F3Bull;
constexpr int64_t GOLD = 0x9E3779B;
enum Lane { EXPLORE = 0, CHOICE = 1, SLIP = 2, SLIP_DIR = 3, START = 4 };

constexpr uint64_t P1 = 1000003ull, M1 = 2147483647ull;
constexpr uint64_t P2 = 999983ull, M2 = 2147483629ull;

constexpr int RULE_Q_LEARNING = 0, RULE_SARSA = 1, RULE_EXPECTED_SARSA = 2;
constexpr int REPEAT_LIMIT = 3;

inline uint64_t mix32(uint64_t x) {
  x ^= x >> 16;
  x = (x * MUL) & M32;
  x ^= x >> 16;
  x = (x * MUL) & M32;
  return x ^ (x >> 16);
}

// uniform(seed, counter, lane) of core/rng.py for one env.
struct Rng {
  uint64_t seed32;
  int64_t hi = -1;
  uint64_t k[5];

  explicit Rng(int64_t seed) : seed32(static_cast<uint64_t>((seed ^ (seed >> 32)) & static_cast<int64_t>(M32))) {}

  inline float operator()(int64_t counter, int lane) {
    const int64_t h_hi = counter >> 32;
    if (h_hi != hi) {
      hi = h_hi;
      for (int l = 0; l < 5; ++l)
        k[l] = mix32(static_cast<uint64_t>((h_hi + static_cast<int64_t>(l + 1) * GOLD) & static_cast<int64_t>(M32)));
    }
    uint64_t h = mix32((static_cast<uint64_t>(counter) & M32) ^ k[lane]);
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
  float kind, eps0, eps_min, decay;  // the schedule's float32 [4] as core.explore
  int64_t plan_n;   // planning steps per real step (0: none)
  int plan_kind;    // 0: prioritized sweeping, 1: Dyna-Q (core.planning.PLANNERS)
  float theta;      // prioritized sweeping's threshold
};

constexpr int PLAN_PRIORITIZED = 0, PLAN_LANE = 12;

// uniform(seed, counter, lane) of core/rng.py, uncached (the planning lane).
inline float uniform_at(int64_t seed, int64_t counter, int lane) {
  const uint64_t s32 = static_cast<uint64_t>((seed ^ (seed >> 32)) & static_cast<int64_t>(M32));
  const uint64_t k = mix32(static_cast<uint64_t>(((counter >> 32) + static_cast<int64_t>(lane + 1) * GOLD) &
                                                 static_cast<int64_t>(M32)));
  uint64_t h = mix32((static_cast<uint64_t>(counter) & M32) ^ k);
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
  const double kind = g.kind, e0 = g.eps0, emin = g.eps_min, dec = g.decay;
  const double i = std::max(static_cast<double>(episode), 1.0);
  double eps;
  if (kind == 0.0) return static_cast<float>(e0);
  if (kind == 1.0)
    eps = e0 - (e0 - emin) * std::min((i - 1.0) / std::max(dec, 1.0), 1.0);
  else if (kind == 2.0)
    eps = e0 * std::pow(dec, i - 1.0);
  else
    eps = e0 / i;
  eps = std::max(eps, emin);
  return static_cast<float>(eps);
}

struct Shared {
  int64_t S, A, W, E;
  const int32_t* next;    // [M, S, A]
  const uint8_t* lmask;   // [M, S] legal bits
  const double* move_len;  // [A]
  std::vector<uint32_t> rule_mask;  // [R, A] candidate bits per reference heading
  std::vector<int> rule_ref;        // 0: goal heading, 1: previous action
  int64_t max_episodes, repeat;
  int64_t max_env_steps;  // per env, over all episodes (INT64_MAX: none)
  bool stop_on_converge, history;
};

struct EnvIn {
  int64_t map, start, goal, max_steps, seed;
  float rp[4];  // goal, straight, diagonal, bump
  float slip;
  const bool* cands;  // [S] or nullptr
  const float* phi;   // [S] shaping potential, or nullptr (no shaping)
  Algo algo;
  int64_t tlen;       // Watkins trace window (0: no traces)
  const float* tw;    // [tlen] trace weights (gamma * lambda) ** age
};

// the columns of the int64 [B, ST_N] state: what an env carries from one episode to the next
enum StateCol {
  ST_CONVERGED = 0, ST_CONV_EP, ST_EPISODE, ST_SUCCESSES, ST_TOTAL, ST_LAST_MOVES, ST_CELL, ST_FINISHED,
  ST_COUNTER, ST_STREAK, ST_SH1, ST_SH2, ST_SLEN, ST_N
};

struct EnvOut {
  float* q;             // [S, A], updated in place
  int64_t* st;          // [ST_N], updated in place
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

template <int A, int RULE, bool HEUR>
void run_env(const Shared& sh, const EnvIn& in, EnvOut& out, Scratch& sc) {
  const int64_t S = sh.S, W = sh.W;
  const uint32_t all = (1u << A) - 1u;
  const int32_t* nxt = sh.next + in.map * S * A;
  const uint8_t* lm_tab = sh.lmask + in.map * S;
  const Algo& g = in.algo;
  const float alpha = g.alpha, gamma = g.gamma;
  const float p_goal = in.rp[0], p_straight = in.rp[1], p_diag = in.rp[2], p_bump = in.rp[3];
  double len[A];  // the length step_cells reports for each heading, as the tracker sums it
  for (int a = 0; a < A; ++a) len[a] = sh.move_len[a];
  const bool slips = in.slip > 0.0f;
  constexpr bool heur = HEUR;
  const bool bt = g.backtracking;
  const int R = static_cast<int>(sh.rule_ref.size());

  int64_t* st = out.st;
  if (st[ST_FINISHED] || st[ST_EPISODE] > out.last) return;
  float* Q = out.q;
  for (int64_t c = 0; c < S; ++c) {
    const uint32_t m = lm_tab[c] ? lm_tab[c] : all;
    for (int a = 0; a < A; ++a)
      if (!((m >> a) & 1u)) Q[c * A + a] = NEG_INF;
  }
  Rng rng(in.seed);

  if (heur) {
    sc.visits.assign(S, 0);
    sc.heading.assign(S, -1);
  }
  auto heading = [&](int64_t c) -> int {
    int8_t h = sc.heading[c];
    if (h < 0) {
      h = static_cast<int8_t>(goal_heading(c, in.goal, W, A));
      sc.heading[c] = h;
    }
    return h;
  };
  if (in.start < 0) {
    sc.start_cells.clear();
    for (int64_t c = 0; c < S; ++c)
      if (in.cands[c]) sc.start_cells.push_back(static_cast<int32_t>(c));
  }
  const int64_t TL = RULE == RULE_Q_LEARNING ? in.tlen : 0;
  const bool tr = TL > 0;
  int64_t tn = 0, tstart = 0;  // the next trace index, the first live one
  if (tr) {
    sc.tr_s.assign(static_cast<size_t>(TL), 0);
    sc.tr_a.assign(static_cast<size_t>(TL), 0);
    sc.tr_i.assign(static_cast<size_t>(TL), -1);
    sc.tr_enter.assign(static_cast<size_t>(S), -1);
  }
  if (bt) {
    const size_t cap = static_cast<size_t>(std::min<int64_t>(in.max_steps, 1 << 16));
    sc.mem_s.resize(cap);
    sc.mem_a.resize(cap);
    sc.mem_r.resize(cap);
  }

  int64_t counter = st[ST_COUNTER], episode = st[ST_EPISODE];
  bool converged = st[ST_CONVERGED] != 0, finished = false;
  int64_t conv_ep = st[ST_CONV_EP], streak = st[ST_STREAK];
  uint64_t sh1 = static_cast<uint64_t>(st[ST_SH1]), sh2 = static_cast<uint64_t>(st[ST_SH2]);
  int64_t slen = st[ST_SLEN];
  int64_t last_moves = st[ST_LAST_MOVES], successes = st[ST_SUCCESSES], total = st[ST_TOTAL];
  double last_oct = *out.last_octile;
  int64_t cell = st[ST_CELL];
  const int64_t plan_n = out.pnext ? g.plan_n : 0;
  const bool prio = plan_n > 0 && g.plan_kind == PLAN_PRIORITIZED;
  const int64_t H = S / W;
  std::vector<PEntry>& heap = sc.heap;
  heap.clear();
  // the queue from the dense table (deterministic: the table alone decides every pop)
  auto rebuild = [&]() {
    heap.clear();
    for (int64_t k = 0; k < S * A; ++k)
      if (out.pprio[k] > 0.0f) heap.push_back(PEntry{out.pprio[k], k});
    std::make_heap(heap.begin(), heap.end(), pe_less);
  };
  if (prio) rebuild();
  auto queue = [&](int64_t k, float p) {  // P = max(P, p) if p > theta
    if (p > g.theta && p > out.pprio[k]) {
      out.pprio[k] = p;
      if (heap.size() >= static_cast<size_t>(4 * S * A)) rebuild();  // drop the stale entries
      heap.push_back(PEntry{p, k});
      std::push_heap(heap.begin(), heap.end(), pe_less);
    }
  };
  auto backup = [&](int64_t k) {  // the Q-learning backup of pair k on the model
    float target;
    if (out.pterm[k]) {
      target = out.preward[k] + 0.0f;
    } else {
      target = out.preward[k] + gamma * max_row<A>(Q + out.pnext[k] * A);
    }
    float& qo = Q[k];
    qo = qo + alpha * (target - qo);
  };
  auto plan = [&]() {
    for (int64_t j = 0; j < plan_n; ++j) {
      if (!prio) {
        const int64_t n = *out.pcount;
        if (n <= 0) continue;
        int64_t i = static_cast<int64_t>(uniform_at(in.seed, counter * plan_n + j, PLAN_LANE) * static_cast<float>(n));
        if (i > n - 1) i = n - 1;
        const int64_t k = out.pvis[i];
        if (out.pnext[k] >= 0) backup(k);
        continue;
      }
      int64_t k = -1;
      while (!heap.empty()) {
        std::pop_heap(heap.begin(), heap.end(), pe_less);
        const PEntry e = heap.back();
        heap.pop_back();
        if (e.p == out.pprio[e.k] && e.p > 0.0f) {
          k = e.k;
          break;
        }
      }
      if (k < 0) continue;  // nothing queued
      out.pprio[k] = 0.0f;
      if (out.pnext[k] < 0) continue;
      backup(k);
      const int64_t s = k / A, y = s / W, x = s % W;
      const float v = max_row<A>(Q + s * A);
      for (int64_t dy = -1; dy <= 1; ++dy)
        for (int64_t dx = -1; dx <= 1; ++dx) {
          const int64_t py = y + dy, px = x + dx;
          if (py < 0 || py >= H || px < 0 || px >= W) continue;
          const int64_t pc = py * W + px;
          for (int a2 = 0; a2 < A; ++a2) {
            const int64_t kp = pc * A + a2;
            if (out.pnext[kp] != s) continue;
            const float t = out.pterm[kp] ? out.preward[kp] + 0.0f : out.preward[kp] + gamma * v;
            queue(kp, std::fabs(t - Q[kp]));
          }
        }
    }
  };

  while (true) {
    // ---- reset (GridProblem.reset_cells, EpisodeTracker.start)
    if (in.start >= 0) {
      cell = in.start;
    } else {
      const int64_t n = static_cast<int64_t>(sc.start_cells.size());
      if (n == 0) {
        cell = 0;
      } else {
        int64_t k = static_cast<int64_t>(rng(counter, START) * static_cast<float>(n));
        if (k > n - 1) k = n - 1;
        cell = sc.start_cells[k];
      }
    }
    int prev = 0;
    int64_t vh = 1;
    if (heur) {
      std::fill(sc.visits.begin(), sc.visits.end(), 0);
      sc.visits[cell] = 1;
      prev = heading(cell);
    }
    uint64_t h1 = static_cast<uint64_t>(cell + 1) % M1, h2 = static_cast<uint64_t>(cell + 1) % M2;
    int64_t plen = 1;
    int64_t t = 0;
    double oct = 0.0;
    bool pending = false;
    int64_t ps = 0;
    int pa = 0;
    float pr = 0.0f;
    size_t mlen = 0;
    int greedy_next = -1;  // argmax of Q(cell) when still valid (Q-learning: from the last target)
    const float eps = epsilon(g, episode, converged);
    bool reached = false;
    tstart = tn;  // the trace is cleared at every episode end

    // ---- steps
    while (true) {
      const uint32_t lm = lm_tab[cell];
      float* qrow = Q + cell * A;
      int a;
      if (rng(counter, EXPLORE) < eps) {
        uint32_t cand = lm;
        if (heur && vh - 1 < REPEAT_LIMIT) {
          const int ag = heading(cell);
          for (int r = 0; r < R; ++r) {
            const int ref = sh.rule_ref[r] == 0 ? ag : prev;
            const uint32_t m = sh.rule_mask[r * A + ref] & lm;
            if (m) {
              cand = m;
              break;
            }
          }
        }
        if (!cand) cand = all;
        a = choose_bit(cand, rng(counter, CHOICE));
      } else {
        a = greedy_next >= 0 ? greedy_next : argmax_row<A>(qrow);
      }
      if (pending) {  // SARSA's deferred update
        const float target = pr + gamma * qrow[a];
        float& qo = Q[ps * A + pa];
        qo = qo + alpha * (target - qo);
        pending = false;
      }
      int ex = a;
      if (slips && rng(counter, SLIP) < in.slip) {
        const int turn = rng(counter, SLIP_DIR) < 0.5f ? -1 : 1;
        ex = ((a + turn) % A + A) % A;
      }
      const int64_t nc = nxt[cell * A + ex];
      const bool bumped = !((lm >> ex) & 1u);
      reached = nc == in.goal;
      const bool is_diag = (A == 8) && (ex & 1);
      float r = is_diag ? p_diag : p_straight;
      r = r + p_bump * static_cast<float>(bumped);
      r = r + p_goal * static_cast<float>(reached);
      if (in.phi) r = (r + gamma * (reached ? 0.0f : in.phi[nc])) - in.phi[cell];  // the learner's reward
      ++counter;
      ++t;
      // the step cap, or the step that spends the env's budget of env steps
      const bool trunc = (t >= in.max_steps || total + t >= sh.max_env_steps) && !reached;
      const uint32_t nlm0 = lm_tab[nc];
      const uint32_t nlm = nlm0 ? nlm0 : all;
      const float* nq = Q + nc * A;
      float target;
      bool now = true;
      int am = -1;
      if constexpr (RULE == RULE_SARSA) {
        if (reached) {
          target = r;
        } else if (trunc) {
          target = r + gamma * expected_value(nq, nlm, eps);
        } else {
          now = false;
          pending = true;
          ps = cell;
          pa = a;
          pr = r;
          target = 0.0f;
        }
      } else if constexpr (RULE == RULE_EXPECTED_SARSA) {
        target = reached ? r + 0.0f : r + gamma * expected_value(nq, nlm, eps);
      } else {
        if (reached) {
          target = r + 0.0f;
        } else {
          float mx;
          am = argmax_max_row<A>(nq, mx);
          target = r + gamma * mx;
        }
      }
      float tq = 0.0f, q_old = 0.0f;
      if (plan_n > 0) {  // the Q-learning target and Q(s, a) before the update (the queue's error)
        q_old = qrow[a];
        if constexpr (RULE == RULE_Q_LEARNING) {
          tq = target;
        } else {
          tq = reached ? r + 0.0f : r + gamma * max_row<A>(nq);
        }
      }
      if (tr) {  // Watkins Q(lambda): Q-learning's update, then the trace's
        float& qo = qrow[a];
        if (qo < max_row<A>(qrow)) tstart = tn;  // not greedy: the trace is cut
        const float d = alpha * (target - qo);
        qo = qo + d;
        sc.tr_enter[cell] = tn;  // replacing: older entries of this state leave
        const int64_t slot = tn % TL;
        sc.tr_s[slot] = static_cast<int32_t>(cell);
        sc.tr_a[slot] = static_cast<uint8_t>(a);
        sc.tr_i[slot] = tn;
        const int64_t n_old = std::min<int64_t>(TL - 1, tn - tstart);
        for (int64_t k = 1; k <= n_old; ++k) {
          const int64_t j = (tn - k) % TL;
          const int64_t sj = sc.tr_s[j];
          if (sc.tr_enter[sj] != tn - k) continue;  // replaced by a later visit of its state
          float& qj = Q[sj * A + sc.tr_a[j]];
          qj = qj + d * in.tw[k];
        }
        ++tn;
      } else if (now) {
        float& qo = qrow[a];
        qo = qo + alpha * (target - qo);
      }
      if (plan_n > 0) {
        const int64_t k = cell * A + a;
        if (out.pnext[k] < 0) out.pvis[(*out.pcount)++] = k;
        out.pnext[k] = nc;
        out.preward[k] = r;
        out.pterm[k] = reached;
        if (prio) queue(k, std::fabs(tq - q_old));
        plan();
      }
      if (bt) {
        if (mlen == sc.mem_s.size()) {
          sc.mem_s.resize(2 * mlen + 1);
          sc.mem_a.resize(2 * mlen + 1);
          sc.mem_r.resize(2 * mlen + 1);
        }
        sc.mem_s[mlen] = static_cast<int32_t>(cell);
        sc.mem_a[mlen] = static_cast<uint8_t>(a);
        sc.mem_r[mlen] = r;
        ++mlen;
      }
      prev = a;
      if (heur) vh = ++sc.visits[nc];
      h1 = (h1 * P1 + static_cast<uint64_t>(nc + 1)) % M1;
      h2 = (h2 * P2 + static_cast<uint64_t>(nc + 1)) % M2;
      ++plen;
      oct += bumped ? 0.0 : len[ex];
      // the row of nc is unchanged since its argmax was taken unless this step updated it
      greedy_next = nc != cell && !tr && plan_n == 0 ? am : -1;  // (a trace or a planning update may have changed any row)
      cell = nc;
      if (reached || trunc) break;
    }

    // ---- episode end: reverse sweep (Alg. 2), stop rule, metrics
    total += t;
    if (reached && bt && mlen > 0) {
      for (size_t k = mlen; k-- > 0;) {
        float target;
        if (k == mlen - 1) {
          target = sc.mem_r[k] + 0.0f;
        } else {
          target = sc.mem_r[k] + gamma * max_row<A>(Q + static_cast<int64_t>(sc.mem_s[k + 1]) * A);
        }
        float& qo = Q[static_cast<int64_t>(sc.mem_s[k]) * A + sc.mem_a[k]];
        qo = qo + alpha * (target - qo);
      }
    }
    const bool same = h1 == sh1 && h2 == sh2 && plen == slen && streak > 0;
    streak = reached ? (same ? streak + 1 : 1) : 0;
    if (reached) {
      sh1 = h1;
      sh2 = h2;
      slen = plen;
      last_moves = t;
      last_oct = oct;
      ++successes;
    }
    const bool newly = !converged && streak >= sh.repeat;
    if (newly) {
      converged = true;
      conv_ep = episode;
    }
    if (sh.history) {
      const int64_t col = episode - out.first;  // first <= episode <= last (checked by train)
      out.steps_hist[col] = static_cast<int32_t>(t);
      out.succ_hist[col] = reached;
    }
    if (episode >= sh.max_episodes || total >= sh.max_env_steps || (newly && sh.stop_on_converge)) {
      finished = true;
      break;
    }
    ++episode;
    if (episode > out.last) break;
  }
  for (int64_t c = 0; c < S; ++c) {  // the illegal slots were never updated: back to q_init
    const uint32_t m = lm_tab[c] ? lm_tab[c] : all;
    for (int a = 0; a < A; ++a)
      if (!((m >> a) & 1u)) Q[c * A + a] = g.q_init;
  }
  st[ST_CONVERGED] = converged;
  st[ST_CONV_EP] = conv_ep;
  st[ST_EPISODE] = episode;
  st[ST_SUCCESSES] = successes;
  st[ST_TOTAL] = total;
  st[ST_LAST_MOVES] = last_moves;
  st[ST_CELL] = cell;
  st[ST_FINISHED] = finished;
  st[ST_COUNTER] = counter;
  st[ST_STREAK] = streak;
  st[ST_SH1] = static_cast<int64_t>(sh1);
  st[ST_SH2] = static_cast<int64_t>(sh2);
  st[ST_SLEN] = slen;
  *out.last_octile = last_oct;
}

template <int A>
void dispatch_a(const Shared& sh, const EnvIn& in, EnvOut& out, Scratch& sc) {
  const bool h = in.algo.heuristic;
  switch (in.algo.rule) {
    case RULE_SARSA:
      return h ? run_env<A, RULE_SARSA, true>(sh, in, out, sc) : run_env<A, RULE_SARSA, false>(sh, in, out, sc);
    case RULE_EXPECTED_SARSA:
      return h ? run_env<A, RULE_EXPECTED_SARSA, true>(sh, in, out, sc)
               : run_env<A, RULE_EXPECTED_SARSA, false>(sh, in, out, sc);
    default:
      return h ? run_env<A, RULE_Q_LEARNING, true>(sh, in, out, sc)
               : run_env<A, RULE_Q_LEARNING, false>(sh, in, out, sc);
  }
}

void dispatch(const Shared& sh, const EnvIn& in, EnvOut& out, Scratch& sc) {
  if (sh.A == 8)
    dispatch_a<8>(sh, in, out, sc);
  else
    dispatch_a<4>(sh, in, out, sc);
}

// Advance every unfinished env from its state (q, state, octile: updated in place) through
// episode `last` at most; returns the history of episodes first..last ([B, last - first + 1],
// zeros where an env ran no such episode; [B, 0] without history).
std::tuple<at::Tensor, at::Tensor> train(
    const at::Tensor& next_cell, const at::Tensor& legal, const at::Tensor& map_index, const at::Tensor& start_cell,
    const at::Tensor& goal_cell, const std::optional<at::Tensor>& start_candidates, const at::Tensor& reward,
    const at::Tensor& max_steps, const std::optional<at::Tensor>& slip_prob, const at::Tensor& seeds,
    const at::Tensor& algo_int, const at::Tensor& algo_float, const at::Tensor& rules, const at::Tensor& move_len,
    int64_t width,
    int64_t max_episodes, int64_t repeat, bool stop_on_converge, bool history, int64_t max_env_steps,
    const std::optional<at::Tensor>& potential, const at::Tensor& q,
    const at::Tensor& state, const at::Tensor& octile, int64_t first, int64_t last, const at::Tensor& trace_len,
    const at::Tensor& trace_off, const at::Tensor& trace_w,
    const std::optional<at::Tensor>& plan_next, const std::optional<at::Tensor>& plan_reward,
    const std::optional<at::Tensor>& plan_terminal, const std::optional<at::Tensor>& plan_visited,
    const std::optional<at::Tensor>& plan_count, const std::optional<at::Tensor>& plan_priority) {
  TORCH_CHECK(next_cell.dim() == 3 && legal.sizes() == next_cell.sizes(), "next_cell and legal must be [M, S, A]");
  const int64_t M = next_cell.size(0), S = next_cell.size(1), A = next_cell.size(2);
  TORCH_CHECK(A == 4 || A == 8, "the native trainer supports 4 or 8 actions, got ", A);
  TORCH_CHECK(width >= 1 && S % width == 0, "width must divide the number of cells");
  const int64_t B = goal_cell.size(0);
  auto chk = [&](const at::Tensor& t, at::ScalarType dt, std::vector<int64_t> shape, const char* name) {
    TORCH_CHECK(t.device().is_cpu(), name, " must be on the CPU");
    TORCH_CHECK(t.scalar_type() == dt, name, " has dtype ", t.scalar_type(), ", expected ", dt);
    TORCH_CHECK(t.sizes() == at::IntArrayRef(shape), name, " has shape ", t.sizes(), ", expected ", at::IntArrayRef(shape));
    TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
  };
  chk(next_cell, at::kLong, {M, S, A}, "next_cell");
  chk(legal, at::kBool, {M, S, A}, "legal");
  chk(map_index, at::kLong, {B}, "map_index");
  chk(start_cell, at::kLong, {B}, "start_cell");
  chk(goal_cell, at::kLong, {B}, "goal_cell");
  chk(reward, at::kFloat, {B, 4}, "reward");
  chk(max_steps, at::kLong, {B}, "max_steps");
  chk(seeds, at::kLong, {B}, "seeds");
  chk(algo_int, at::kLong, {B, 8}, "algo_int");
  chk(algo_float, at::kFloat, {B, 9}, "algo_float");
  TORCH_CHECK(rules.dim() == 2 && rules.size(1) == 2, "rules must be [R, 2]");
  chk(rules, at::kLong, {rules.size(0), 2}, "rules");
  chk(move_len, at::kDouble, {A}, "move_len");
  if (start_candidates.has_value()) chk(*start_candidates, at::kBool, {B, S}, "start_candidates");
  if (slip_prob.has_value()) chk(*slip_prob, at::kFloat, {B}, "slip_prob");
  if (potential.has_value()) chk(*potential, at::kFloat, {B, S}, "potential");
  TORCH_CHECK(max_episodes >= 1 && repeat >= 1, "max_episodes and repeat must be >= 1");
  TORCH_CHECK(max_env_steps >= 1, "max_env_steps must be >= 1");
  TORCH_CHECK(first >= 1 && first <= last && last <= max_episodes, "need 1 <= first <= last <= max_episodes");
  chk(q, at::kFloat, {B, S, A}, "q");
  chk(state, at::kLong, {B, ST_N}, "state");
  chk(octile, at::kDouble, {B}, "octile");
  chk(trace_len, at::kLong, {B}, "trace_len");
  chk(trace_off, at::kLong, {B}, "trace_off");
  TORCH_CHECK(trace_w.dim() == 1, "trace_w must be 1-d");
  chk(trace_w, at::kFloat, {trace_w.size(0)}, "trace_w");
  const bool planning = plan_next.has_value();
  if (planning) {
    TORCH_CHECK(plan_reward.has_value() && plan_terminal.has_value() && plan_visited.has_value() &&
                plan_count.has_value() && plan_priority.has_value(), "the planning model needs all six tensors");
    chk(*plan_next, at::kLong, {B, S * A}, "plan_next");
    chk(*plan_reward, at::kFloat, {B, S * A}, "plan_reward");
    chk(*plan_terminal, at::kBool, {B, S * A}, "plan_terminal");
    chk(*plan_visited, at::kLong, {B, S * A}, "plan_visited");
    chk(*plan_count, at::kLong, {B}, "plan_count");
    chk(*plan_priority, at::kFloat, {B, S * A}, "plan_priority");
    const int64_t* pn = plan_next->data_ptr<int64_t>();
    const int64_t* pv = plan_visited->data_ptr<int64_t>();
    const int64_t* pc = plan_count->data_ptr<int64_t>();
    for (int64_t b = 0; b < B; ++b) {
      TORCH_CHECK(pc[b] >= 0 && pc[b] <= S * A, "env ", b, ": plan_count out of range");
      for (int64_t k = 0; k < S * A; ++k) {
        TORCH_CHECK(pn[b * S * A + k] >= -1 && pn[b * S * A + k] < S, "env ", b, ": plan_next out of range");
        if (k < pc[b]) TORCH_CHECK(pv[b * S * A + k] >= 0 && pv[b * S * A + k] < S * A, "env ", b,
                                   ": plan_visited out of range");
      }
    }
  }

  // tables: int32 next cells and legal bitmasks per (map, cell)
  const int64_t* nc64 = next_cell.data_ptr<int64_t>();
  const bool* lg = legal.data_ptr<bool>();
  std::vector<int32_t> next32(static_cast<size_t>(M * S * A));
  std::vector<uint8_t> lmask(static_cast<size_t>(M * S));
  for (int64_t i = 0; i < M * S; ++i) {
    uint32_t m = 0;
    for (int64_t a = 0; a < A; ++a) {
      const int64_t v = nc64[i * A + a];
      TORCH_CHECK(v >= 0 && v < S, "next_cell out of range");
      next32[i * A + a] = static_cast<int32_t>(v);
      if (lg[i * A + a]) m |= 1u << a;
    }
    lmask[i] = static_cast<uint8_t>(m);
  }

  Shared sh;
  sh.S = S;
  sh.A = A;
  sh.W = width;
  sh.E = max_episodes;
  sh.next = next32.data();
  sh.lmask = lmask.data();
  sh.move_len = move_len.data_ptr<double>();
  sh.max_episodes = max_episodes;
  sh.repeat = repeat;
  sh.max_env_steps = max_env_steps;
  sh.stop_on_converge = stop_on_converge;
  sh.history = history;
  const int64_t R = rules.size(0);
  const int64_t* rl = rules.data_ptr<int64_t>();
  sh.rule_mask.assign(static_cast<size_t>(R * A), 0u);
  for (int64_t r = 0; r < R; ++r) {
    const int64_t kind = rl[2 * r], param = rl[2 * r + 1];
    TORCH_CHECK(kind == 0 || kind == 1, "rule kind must be 0 (TowardGoal) or 1 (KeepHeading)");
    sh.rule_ref.push_back(static_cast<int>(kind));
    for (int h = 0; h < A; ++h) {
      uint32_t m = 0;
      for (int a = 0; a < A; ++a) {
        const int d = circ(a, h, static_cast<int>(A));
        if (kind == 0 ? d == param : d <= param) m |= 1u << a;
      }
      sh.rule_mask[r * A + h] = m;
    }
  }

  const int64_t* mi = map_index.data_ptr<int64_t>();
  const int64_t* st = start_cell.data_ptr<int64_t>();
  const int64_t* gc = goal_cell.data_ptr<int64_t>();
  const float* rw = reward.data_ptr<float>();
  const int64_t* ms = max_steps.data_ptr<int64_t>();
  const int64_t* sd = seeds.data_ptr<int64_t>();
  const int64_t* ai = algo_int.data_ptr<int64_t>();
  const float* af = algo_float.data_ptr<float>();
  const bool* cands = start_candidates.has_value() ? start_candidates->data_ptr<bool>() : nullptr;
  const float* slip = slip_prob.has_value() ? slip_prob->data_ptr<float>() : nullptr;
  const int64_t* tl = trace_len.data_ptr<int64_t>();
  const int64_t* to = trace_off.data_ptr<int64_t>();
  const float* twp = trace_w.data_ptr<float>();
  const float* pot = potential.has_value() ? potential->data_ptr<float>() : nullptr;
  for (int64_t b = 0; b < B; ++b) {
    TORCH_CHECK(mi[b] >= 0 && mi[b] < M, "env ", b, ": map_index out of range");
    TORCH_CHECK(gc[b] >= 0 && gc[b] < S, "env ", b, ": goal_cell out of range");
    TORCH_CHECK(st[b] < S, "env ", b, ": start_cell out of range");
    TORCH_CHECK(st[b] >= 0 || cands != nullptr, "env ", b, ": a random start needs start_candidates");
    TORCH_CHECK(ms[b] >= 1, "env ", b, ": max_steps must be >= 1");
    TORCH_CHECK(ai[b * 8] >= 0 && ai[b * 8] <= 2, "env ", b, ": unknown update rule");
    TORCH_CHECK(!ai[b * 8 + 5] || pot != nullptr, "env ", b, ": shaping needs the potential");
    TORCH_CHECK(tl[b] >= 0 && to[b] >= 0 && to[b] + tl[b] <= trace_w.size(0), "env ", b, ": trace table out of range");
    TORCH_CHECK(tl[b] == 0 || ai[b * 8] == RULE_Q_LEARNING, "env ", b, ": Watkins traces need the Q-learning rule");
    TORCH_CHECK(ai[b * 8 + 6] >= 0 && (ai[b * 8 + 6] == 0 || planning), "env ", b,
                ": planning_steps > 0 needs the planning model");
  }
  int64_t* sp = state.data_ptr<int64_t>();
  for (int64_t b = 0; b < B; ++b) {
    const int64_t* s = sp + b * ST_N;
    TORCH_CHECK(s[ST_FINISHED] || (s[ST_EPISODE] >= first && s[ST_EPISODE] <= max_episodes),
                "env ", b, ": its next episode ", s[ST_EPISODE], " is not in ", first, "..", max_episodes);
    TORCH_CHECK(s[ST_CELL] >= 0 && s[ST_CELL] < S && s[ST_COUNTER] >= 0, "env ", b, ": state out of range");
  }

  auto fopt = at::TensorOptions().device(at::kCPU);
  const int64_t EH = history ? last - first + 1 : 0;
  at::Tensor steps_hist = at::zeros({B, EH}, fopt.dtype(at::kInt));
  at::Tensor succ_hist = at::zeros({B, EH}, fopt.dtype(at::kBool));
  float* qp = q.data_ptr<float>();
  double* op = octile.data_ptr<double>();
  int32_t* shp = steps_hist.data_ptr<int32_t>();
  bool* ssp = succ_hist.data_ptr<bool>();

  std::atomic<int64_t> next_env{0};
  const int64_t n_workers = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), B));
  at::parallel_for(0, n_workers, 1, [&](int64_t w0, int64_t w1) {
    for (int64_t w = w0; w < w1; ++w) {
      Scratch sc;
      for (int64_t b = next_env.fetch_add(1); b < B; b = next_env.fetch_add(1)) {
        EnvIn in;
        in.map = mi[b];
        in.start = st[b];
        in.goal = gc[b];
        in.max_steps = ms[b];
        in.seed = sd[b];
        for (int i = 0; i < 4; ++i) in.rp[i] = rw[b * 4 + i];
        in.slip = slip ? slip[b] : 0.0f;
        in.cands = cands ? cands + b * S : nullptr;
        const int64_t* ib = ai + b * 8;
        const float* fb = af + b * 9;
        in.algo = Algo{static_cast<int>(ib[0]), ib[1] != 0, ib[2] != 0, ib[3] != 0, ib[4], ib[5] != 0,
                       fb[0], fb[1], fb[2], fb[3], fb[4], fb[5], fb[6], fb[7],
                       ib[6], static_cast<int>(ib[7]), fb[8]};
        in.tlen = tl[b];
        in.tw = twp + to[b];
        in.phi = in.algo.shaping ? pot + b * S : nullptr;
        EnvOut out;
        out.q = qp + b * S * A;
        out.st = sp + b * ST_N;
        out.last_octile = op + b;
        out.steps_hist = shp + b * EH;
        out.succ_hist = ssp + b * EH;
        out.first = first;
        out.last = last;
        const int64_t K = S * A;
        out.pnext = planning ? plan_next->data_ptr<int64_t>() + b * K : nullptr;
        out.preward = planning ? plan_reward->data_ptr<float>() + b * K : nullptr;
        out.pterm = planning ? plan_terminal->data_ptr<bool>() + b * K : nullptr;
        out.pvis = planning ? plan_visited->data_ptr<int64_t>() + b * K : nullptr;
        out.pcount = planning ? plan_count->data_ptr<int64_t>() + b : nullptr;
        out.pprio = planning ? plan_priority->data_ptr<float>() + b * K : nullptr;
        dispatch(sh, in, out, sc);
      }
    }
  });
  return {steps_hist, succ_hist};
}

}  // namespace

TORCH_LIBRARY(iql_torch_native, m) {
  m.def(
      "train(Tensor next_cell, Tensor legal, Tensor map_index, Tensor start_cell, Tensor goal_cell, "
      "Tensor? start_candidates, Tensor reward, Tensor max_steps, Tensor? slip_prob, Tensor seeds, "
      "Tensor algo_int, Tensor algo_float, Tensor rules, Tensor move_len, int width, int max_episodes, int repeat, "
      "bool stop_on_converge, bool history, int max_env_steps, Tensor? potential, Tensor(a!) q, Tensor(b!) state, "
      "Tensor(c!) octile, int first, int last, Tensor trace_len, Tensor trace_off, Tensor trace_w, "
      "Tensor(d!)? plan_next=None, Tensor(e!)? plan_reward=None, Tensor(f!)? plan_terminal=None, "
      "Tensor(g!)? plan_visited=None, Tensor(h!)? plan_count=None, Tensor(i!)? plan_priority=None) -> (Tensor, Tensor)");
}

TORCH_LIBRARY_IMPL(iql_torch_native, CPU, m) { m.impl("train", &train); }
