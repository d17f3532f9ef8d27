/* The reference for `cellctl bench loop`: a 1 kHz loop on clock_nanosleep with
 * absolute deadlines, at the priority and CPU the Python loop gets. It measures the
 * wake-up lateness and the period of every tick and prints them as JSON. Like the
 * Python loop it re-anchors its schedule after a stall of more than five periods.
 * Built with `cc -O2` by the benchmark, on the spot. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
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
    long late = 0;
    for (long i = 0; i < n; i++) late += v[i] > late_ns;
    qsort(v, n, sizeof v[0], cmp);
    printf("\"%s\": {\"p50_us\": %.2f, \"p99_us\": %.2f, \"p999_us\": %.2f, "
           "\"max_us\": %.2f, \"late\": %ld}", name, pct(v, n, 0.5), pct(v, n, 0.99),
           pct(v, n, 0.999), v[n - 1] / 1000.0, late);
}

int main(int argc, char **argv) {
    if (argc != 5 && argc != 6) {
        fprintf(stderr, "usage: rtloop PERIOD_NS TICKS PRIORITY CPU [raw]\n");
        return 2;
    }
    int raw = argc == 6 && strcmp(argv[5], "raw") == 0;
    long long period = atoll(argv[1]);
    long n = atol(argv[2]);
    int prio = atoi(argv[3]), cpu = atoi(argv[4]);
    int fifo = 0, locked = 0;
    cpu_set_t set; CPU_ZERO(&set); CPU_SET(cpu, &set);
    sched_setaffinity(0, sizeof set, &set);
    struct sched_param sp = { .sched_priority = prio };
    if (prio > 0 && sched_setscheduler(0, SCHED_FIFO, &sp) == 0) fifo = 1;
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) locked = 1;
    /* the same PM QoS request as the Python loop: no deep idle while running */
    int qos = open("/dev/cpu_dma_latency", O_WRONLY);
    if (qos >= 0) { int zero = 0; if (write(qos, &zero, sizeof zero) != sizeof zero) qos = -1; }
    long long *late = calloc(n, sizeof *late), *per = calloc(n, sizeof *per);
    if (!late || !per) return 1;
    struct timespec now, next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    long long prev = ns(&next);
    for (long k = 0; k < n; k++) {
        next.tv_nsec += period;
        while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; next.tv_sec++; }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR) {}
        clock_gettime(CLOCK_MONOTONIC, &now);
        late[k] = ns(&now) - ns(&next);
        per[k] = ns(&now) - prev;
        prev = ns(&now);
        /* the Python loop's policy (cellctl.runtime.rt.Deadlines): far behind after a
         * stall, start the schedule afresh rather than run a burst of late ticks */
        if (late[k] > 5 * period) next = now;
    }
    printf("{\"fifo\": %s, \"memory_locked\": %s, \"cpu_dma_latency\": %s, ",
           fifo ? "true" : "false", locked ? "true" : "false", qos >= 0 ? "true" : "false");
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
