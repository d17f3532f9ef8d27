/* The reference for `cellctl bench loop`: a 1 kHz loop on clock_nanosleep with
 * absolute deadlines, at the priority and CPU the Python loop gets. It measures the
 * wake-up lateness and the period of every tick and prints them as JSON. Like the
 * Python loop (cellctl.runtime.rt.Deadlines) it skips the deadlines a stall of more
 * than a period missed, keeping its grid.
 *
 * With GRID_NS (a CLOCK_MONOTONIC time in ns, the Python loop's deadline grid) its
 * deadlines are set half a period off that grid, so that it can run beside the
 * Python loop on the same core in the same run (`bench loop --hil`, where the Python
 * loop cannot be paused). It stops after TICKS ticks or at SIGTERM/SIGINT, and
 * prints what it measured either way.
 * Built with `cc -O2` by the benchmark, on the spot. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <unistd.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

static long long ns(const struct timespec *t) { return t->tv_sec * 1000000000LL + t->tv_nsec; }
static int cmp(const void *a, const void *b) {
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}
static double pct(long long *v, long n, double q) {
    long i = (long)(q * (n - 1));
    return v[i] / 1000.0;
}
static void stats(const char *name, long long *v, long n, long long late_ns) {
    if (n == 0) { printf("\"%s\": null", name); return; }
    long late = 0;
    for (long i = 0; i < n; i++) late += v[i] > late_ns;
    qsort(v, n, sizeof v[0], cmp);
    printf("\"%s\": {\"p50_us\": %.2f, \"p99_us\": %.2f, \"p999_us\": %.2f, "
           "\"max_us\": %.2f, \"late\": %ld}", name, pct(v, n, 0.5), pct(v, n, 0.99),
           pct(v, n, 0.999), v[n - 1] / 1000.0, late);
}

static volatile sig_atomic_t stop_asked = 0;
static void on_stop(int sig) { (void)sig; stop_asked = 1; }

/* The first deadline: a period from now, moved onto the grid half a period off
 * GRID_NS. */
static void first_deadline(struct timespec *next, long long period, long long grid) {
    long long t = ns(next) + period;
    long long off = ((t - grid - period / 2) % period + period) % period;
    t -= off;
    if (t <= ns(next)) t += period;
    next->tv_sec = t / 1000000000LL;
    next->tv_nsec = t % 1000000000LL;
}

int main(int argc, char **argv) {
    if (argc < 5 || argc > 7) {
        fprintf(stderr, "usage: rtloop PERIOD_NS TICKS PRIORITY CPU [raw|stats] [GRID_NS]\n");
        return 2;
    }
    int raw = argc >= 6 && strcmp(argv[5], "raw") == 0;
    int on_grid = argc == 7;
    long long grid = on_grid ? atoll(argv[6]) : 0;
    long long period = atoll(argv[1]);
    long n = atol(argv[2]);
    int prio = atoi(argv[3]), cpu = atoi(argv[4]);
    int fifo = 0, locked = 0;
    cpu_set_t set; CPU_ZERO(&set); CPU_SET(cpu, &set);
    sched_setaffinity(0, sizeof set, &set);
    /* memory locked (its pages faulted in) before the priority is raised: beside the
     * Python loop, on its core, a set-up at a higher priority would stall it */
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) locked = 1;
    long long *late = calloc(n, sizeof *late), *per = calloc(n, sizeof *per);
    if (!late || !per) return 1;
    /* the same PM QoS request as the Python loop: no deep idle while running */
    int qos = open("/dev/cpu_dma_latency", O_WRONLY);
    if (qos >= 0) { int zero = 0; if (write(qos, &zero, sizeof zero) != sizeof zero) qos = -1; }
    struct sched_param sp = { .sched_priority = prio };
    if (prio > 0 && sched_setscheduler(0, SCHED_FIFO, &sp) == 0) fifo = 1;
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_stop;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    struct timespec now, next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    long long prev = ns(&next);
    if (on_grid) {
        first_deadline(&next, period, grid);
        prev = ns(&next) - period;
        next.tv_nsec -= period;  /* the loop adds it back */
        while (next.tv_nsec < 0) { next.tv_nsec += 1000000000L; next.tv_sec--; }
    }
    long long first_ns = ns(&next) + period;
    long k = 0;
    for (; k < n && !stop_asked; k++) {
        next.tv_nsec += period;
        while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; next.tv_sec++; }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR
               && !stop_asked) {}
        if (stop_asked) break;
        clock_gettime(CLOCK_MONOTONIC, &now);
        late[k] = ns(&now) - ns(&next);
        per[k] = ns(&now) - prev;
        prev = ns(&now);
        /* the Python loop's policy (cellctl.runtime.rt.Deadlines): more than a period
         * late, skip the deadlines missed rather than run a burst of late ticks */
        if (late[k] > period) {
            long long t = ns(&next) + late[k] / period * period;
            next.tv_sec = t / 1000000000LL;
            next.tv_nsec = t % 1000000000LL;
        }
    }
    n = k;
    /* the report at the normal priority, for the same reason */
    struct sched_param normal = { .sched_priority = 0 };
    sched_setscheduler(0, SCHED_OTHER, &normal);
    printf("{\"fifo\": %s, \"memory_locked\": %s, \"cpu_dma_latency\": %s, "
           "\"first_deadline_ns\": %lld, \"ticks\": %ld, ",
           fifo ? "true" : "false", locked ? "true" : "false", qos >= 0 ? "true" : "false",
           first_ns, n);
    if (raw) {  /* every tick, for the caller's statistics (the same as the Python loop's) */
        printf("\"lateness_ns\": [");
        for (long i = 0; i < n; i++) printf(i ? ",%lld" : "%lld", late[i]);
        printf("], \"period_ns\": [");
        for (long i = 0; i < n; i++) printf(i ? ",%lld" : "%lld", per[i]);
        printf("]}\n");
        return 0;
    }
    stats("lateness", late, n, 1000000LL);
    printf(", ");
    for (long i = 0; i < n; i++) per[i] = llabs(per[i] - period);
    stats("period_jitter", per, n, 1000000LL);
    printf("}\n");
    return 0;
}
